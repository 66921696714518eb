"""The ODE world of the humanoid: resetting, PD and stepping, contact sensing, reading the state.

The simulator knows nothing of learning. Its hot path is :meth:`Simulator.step_control`: per
0.2 ms physics step it runs collision detection (only pairs that may touch reach the near
callback, thanks to category/collide bits), the explicit PD torque on every joint, one
``dWorldStep`` (or ``dWorldQuickStep``) and the task's per-step reward. Two implementations of
that loop give the same results bit for bit: the compiled one (robot/cloop.c, the default,
``SimConfig(loop="c")``; robot/compiled.py holds it and its touch log) and the Python one
(``loop="python"``, the reference, used with a one-line warning where the library cannot be
built or loaded).
robot/world.py builds the world, robot/contact.py filters contacts, robot/kinematics.py poses.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np
import ode

from robot import cloop, contact
from robot.compiled import CompiledLoop, Steps
from robot.contact import CONTACT_THRESHOLD, TOUCH_LOG_FLUSH
from robot.kinematics import axis_angle, forward_kinematics, quat_to_rot, rot_to_quat
from robot.model import BASE, Pose
from robot.simconfig import (
    STEP_FUNCTIONS,
    PhaseTimer,
    SimConfig,
    SimulationDiverged,
    StepReward,
)
from robot.world import World, build_world, near_callback, reseed_ode

# Also imported from here: the pose helpers (tasks/maze.py) and STEP_FUNCTIONS (lsf_cli/main.py).
__all__ = [
    "STEP_FUNCTIONS", "SimConfig", "SimulationDiverged", "Simulator", "StepReward",
    "axis_angle", "forward_kinematics", "quat_to_rot", "rot_to_quat",
]


#: Per joint: (index, angle(), angle rate(), add torque(tau), target) (Simulator.pd_joints).
PdJoints = tuple[tuple[int, Callable[[], float], Callable[[], float], Callable[[float], None],
                       float], ...]


def apply_pd(joints: PdJoints, kp: float, kd: float, tau_max: float, taus: list[float]) -> None:
    """One physics step's explicit PD on every joint (robot/cloop.c does the same):
    tau = kp (q* - q) - kd dq/dt, clipped to [-tau_max, tau_max], applied and kept in ``taus``."""
    for i, angle, angle_rate, add_torque, target in joints:
        tau = kp * (target - angle()) - kd * angle_rate()
        if tau > tau_max:
            tau = tau_max
        elif tau < -tau_max:
            tau = -tau_max
        add_torque(tau)
        taus[i] = tau


class Simulator:
    """The humanoid in ODE. ``reset(pose)``, then ``step_control(targets, n)`` repeatedly."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.model = self.config.model
        m = self.model
        self.n_links = len(m.links)
        self.n_joints = len(m.joints)
        self.dt = m.time_step
        self._filter_ba: tuple[np.ndarray, np.ndarray] | None = None  # on first use (scipy)
        self._w: World | None = None
        self.time = 0.0
        self.physics_steps = 0
        self._counters = [0, 0]
        self.ode_seconds = 0.0  # wall time spent inside the world step function
        self._touch_log: list[int] = []
        self._filter_zi: np.ndarray | None = None
        self.contact_level = np.zeros(self.n_links)
        self._touched_since_mark = np.zeros(self.n_links, dtype=bool)
        self._taus = [0.0] * self.n_joints
        # The compiled loop with its touch-mask log (None: the Python loop).
        self._compiled: CompiledLoop | None = None
        #: None, or CPU seconds per phase (robot.cloop.PROFILE_SLOTS) added by the compiled
        #: loop: every phase, or only the world step's if not ``profile_all`` (benchmarks).
        self.profile: np.ndarray | None = None
        self.profile_all = True
        #: None, or a profiler's hook that wraps the Python loop's calls (PhaseTimer)
        self.phase_timer: PhaseTimer | None = None

    def reset(
        self, pose: str | Pose = "lying", walls: tuple[tuple[float, ...], ...] | None = None
    ) -> None:
        """Rebuild the world standing at rest, then impose ``pose`` kinematically
        (docs/humanoid-model.md §2).

        ``walls`` (boxes as in SimConfig.walls) replace the config's walls for this episode.
        """
        if isinstance(pose, str):
            pose = self.model.pose(pose)
        if len(pose.q) != self.n_joints:
            raise ValueError(f"pose {pose.name!r} has {len(pose.q)} joint angles, need 17")
        reseed_ode()
        w = self._w = build_world(self.model, self.config.walls if walls is None else walls)
        for body, (p, r) in zip(w.bodies, forward_kinematics(self.model, pose), strict=True):
            body.setPosition(tuple(p))
            body.setQuaternion(rot_to_quat(r))
        self.time = 0.0
        self.physics_steps = 0
        self.ode_seconds = 0.0
        self._filter_zi = None
        self._touch_log.clear()
        self.contact_level = np.zeros(self.n_links)
        self._touched_since_mark[:] = False
        self._bind_hot_path(w)

    def _bind_hot_path(self, w: World) -> None:
        """Pre-bind everything the per-physics-step loop touches (it runs 5000 times per s)."""
        cfg = self.config
        world = w.world
        counters = self._counters = [0, 0]  # contact points so far, this step's floor-touch mask
        self._near = near_callback(w, self.model.surface, counters)
        self._space_collide = w.space.collide
        self._world_step = world.step if cfg.step_function == "step" else world.quickStep
        if cfg.step_function == "quick":
            world.setQuickStepNumIterations(cfg.quick_iterations)
        self._group_empty = w.group.empty
        self._pd_loop = [(h.getAngle, h.getAngleRate, h.addTorque) for h in w.joints]
        touch = None
        if self._compiled is not None:
            self._compiled.close()
            touch, self._compiled = self._compiled.touch, None  # its buffer serves again
        self._compiled = CompiledLoop.open(w, self.model, cfg, touch)

    @property
    def loop(self) -> str:
        """The loop in use since the last reset: "c" or "python"."""
        return "c" if self._compiled is not None else "python"

    # ---------------------------------------------------------------- stepping
    def step_control(
        self,
        q_target: Sequence[float],
        n_steps: int,
        on_step: Callable[[], None] | None = None,
    ) -> None:
        """Hold the 17 PD targets ``q_target`` for ``n_steps`` physics steps.

        Per step: collide → PD torque on every joint → world step → empty the contact group →
        ``on_step()`` (a task's per-physics-step reward, if given).
        """
        if self._w is None:
            raise RuntimeError("Simulator.reset() must be called before step_control()")
        if self._compiled is not None:
            if len(q_target) != self.n_joints:
                raise ValueError(f"{len(q_target)} PD targets given, need {self.n_joints}")
            if isinstance(on_step, StepReward) or on_step is None:
                self.run_rows(np.asarray(q_target, dtype=np.float64)[None, :], n_steps, on_step)
            else:  # any other per-step callable: one compiled step at a time, then it
                self._booked(self._compiled.run(q_target, n_steps, on_step, self.profile,
                                                self.profile_all))
            return
        if isinstance(on_step, StepReward):
            on_step = on_step.python
        pd = self.model.pd
        kp, kd, tau_max = pd.kp, pd.kd, pd.tau_max
        loop = self.pd_joints(q_target)
        collide, near = self._space_collide, self._near
        step, empty = self._world_step, self._group_empty
        pd_step = apply_pd
        timer = self.phase_timer
        if timer is not None:  # a profiler's: the same calls, timed (experiments/bench/profile.py)
            collide, pd_step = timer.wrap("collide", collide), timer.wrap("pd", apply_pd)
            step, empty = timer.wrap("world_step", step), timer.wrap("collide", empty)
            if on_step is not None:
                on_step = timer.wrap("reward", on_step)
        dt = self.dt
        log = self._touch_log
        taus = self._taus
        clock = time.perf_counter
        ode_s = 0.0
        counters = self._counters
        for _ in range(n_steps):
            counters[1] = 0
            collide(None, near)
            pd_step(loop, kp, kd, tau_max, taus)
            t0 = clock()
            step(dt)
            ode_s += clock() - t0
            empty()
            log.append(counters[1])
            if on_step is not None:
                on_step()
        self.physics_steps += n_steps
        self.time = self.physics_steps * dt
        self.ode_seconds += ode_s
        if len(log) > TOUCH_LOG_FLUSH:
            self.update_contact_filter()
        self._check_divergence()

    def pd_joints(self, q_target: Sequence[float]) -> PdJoints:
        """Per joint (index, angle, angle rate, add torque, target) for the Python loop's
        PD (:func:`apply_pd`) while ``q_target`` is held."""
        return tuple(
            (i, angle, rate, add, float(t))
            for i, ((angle, rate, add), t) in enumerate(zip(self._pd_loop, q_target, strict=True))
        )

    def step_controls(
        self,
        targets: np.ndarray,
        n_steps: int,
        on_step: Callable[[], None] | None = None,
    ) -> None:
        """``step_control(row, n_steps, on_step)`` for each row of ``targets`` (n, 17) in turn
        (one action's control steps), with the same results bit for bit. The compiled loop runs
        them in one call when ``on_step`` is a StepReward (or None) and ``step_control`` is not
        wrapped on the instance (experiments/run/poses.py samples poses per control step)."""
        if (self._compiled is not None and "step_control" not in vars(self)
                and (on_step is None or isinstance(on_step, StepReward))):
            self.run_rows(targets, n_steps, on_step)
            return
        for row in targets:
            self.step_control(row, n_steps, on_step)

    def run_rows(self, targets: np.ndarray, n_steps: int, on_step: StepReward | None) -> None:
        """step_control(row, n_steps, on_step) for each row, in one call of the compiled loop
        (which must be in use: ``loop == "c"``), whatever wraps the instance's methods."""
        if self._compiled is None:
            raise RuntimeError("run_rows needs the compiled loop (Simulator.loop == 'c')")
        targets = np.ascontiguousarray(targets, dtype=np.float64)
        if targets.ndim != 2 or targets.shape[1] != self.n_joints:
            raise ValueError(f"PD target rows of shape {targets.shape} given, need (n, "
                             f"{self.n_joints})")
        self._booked(self._compiled.run_rows(targets, n_steps, on_step, self.profile,
                                             self.profile_all))

    def _booked(self, steps: Steps) -> None:
        """Count the compiled loop's steps, flush a full touch log, raise on divergence."""
        assert self._compiled is not None
        n, ode_s, code = steps
        self.physics_steps += n
        self.time = self.physics_steps * self.dt
        self.ode_seconds += ode_s
        if self._compiled.touch_n > TOUCH_LOG_FLUSH:
            self.update_contact_filter()
        if code != cloop.OK:
            self._check_divergence()  # the same checks in Python, for the same message
            raise SimulationDiverged(f"divergence at t={self.time:.4f} s")  # unreachable

    @property
    def contact_points(self) -> int:
        """Contact points created since the reset, summed over physics steps."""
        if self._compiled is not None:
            return self._compiled.loop.contacts
        return self._counters[0]

    def last_torques(self) -> np.ndarray:
        """The 17 PD torques applied in the last physics step (clipped to ±tau_max)."""
        if self._compiled is not None:
            return self._compiled.loop.taus.copy()
        return np.array(self._taus)

    def _check_divergence(self) -> None:
        w = self.world
        cfg = self.config
        rates = [h.getAngleRate() for h in w.joints]
        v = w.bodies[BASE].getLinearVel()
        p = w.bodies[BASE].getPosition()
        vals = rates + list(v) + list(p)
        if not all(math.isfinite(x) for x in vals):
            raise SimulationDiverged(f"NaN or inf in the physics state at t={self.time:.4f} s")
        worst = max(abs(r) for r in rates)
        if worst > cfg.max_joint_rate:
            raise SimulationDiverged(
                f"joint rate {worst:.3g} rad/s beyond {cfg.max_joint_rate:g} at t={self.time:.4f} s"
            )
        speed = math.sqrt(sum(c * c for c in v))
        if speed > cfg.max_base_speed:
            raise SimulationDiverged(
                f"base speed {speed:.3g} m/s beyond {cfg.max_base_speed:g} at t={self.time:.4f} s"
            )

    # ---------------------------------------------------------------- contact sensing
    def update_contact_filter(self) -> np.ndarray:
        """Run the ground-contact low-pass over the physics steps since the last call.

        Returns the filtered contact level per link; a link counts as touching the floor while
        its level is above 0.1. Whether a link touched since :meth:`mark_contacts` is kept too.
        """
        compiled = self._compiled if self._compiled is not None and self._compiled.touch_n \
            else None
        if compiled is not None:
            masks = compiled.take_masks()
        elif self._touch_log:
            masks = np.asarray(self._touch_log, dtype=np.int64)
            self._touch_log.clear()
        else:
            return self.contact_level
        if self._filter_ba is None:
            self._filter_ba = contact.filter_coefficients(self.dt)
        b, a = self._filter_ba
        if self._filter_zi is None:
            # reset at the episode's first step, pre-run to steady state on that step's flags
            self._filter_zi = contact.initial_state(b, a, masks[0], self.n_links)
        if compiled is not None:  # the compiled loop's masks: the same filter in C (cloop.c)
            self.contact_level = compiled.loop.contact_filter(
                b / a[0], a / a[0], masks, self._filter_zi, CONTACT_THRESHOLD,
                self.contact_level, self._touched_since_mark)
            return self.contact_level
        self.contact_level, self._filter_zi = contact.lowpass(
            b, a, masks, self._filter_zi, self._touched_since_mark)
        return self.contact_level

    def mark_contacts(self) -> None:
        """Start a new window for :meth:`touched_since_mark` (e.g. at an action's start)."""
        self.update_contact_filter()
        self._touched_since_mark[:] = False

    def touched_since_mark(self) -> np.ndarray:
        """Per link: did the filtered floor contact exceed 0.1 since the last mark?"""
        self.update_contact_filter()
        return self._touched_since_mark.copy()

    def ground_contacts(self) -> np.ndarray:
        """Per link: filtered floor contact above 0.1 now."""
        return self.update_contact_filter() > CONTACT_THRESHOLD

    # ---------------------------------------------------------------- reading the state
    @property
    def world(self) -> World:
        """The ODE world, bodies, joints and geoms that ``reset`` built."""
        w = self._w
        if w is None:
            raise RuntimeError("Simulator.reset() must be called before reading the state")
        return w

    @property
    def bodies(self) -> list[ode.Body]:
        return self.world.bodies

    def joint_angles(self) -> np.ndarray:
        return np.array([h.getAngle() for h in self.world.joints])

    def joint_rates(self) -> np.ndarray:
        return np.array([h.getAngleRate() for h in self.world.joints])

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Base (torso) position and quaternion (w, x, y, z)."""
        b = self.world.bodies[BASE]
        return np.array(b.getPosition()), np.array(b.getQuaternion())

    def base_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Base linear and angular velocity in the world frame."""
        b = self.world.bodies[BASE]
        return np.array(b.getLinearVel()), np.array(b.getAngularVel())

    def base_rotation(self) -> np.ndarray:
        return np.array(self.world.bodies[BASE].getRotation()).reshape(3, 3)

    def heading(self) -> float:
        """psi = atan2(R12, R02): floor projection of the body z axis (docs/algorithms.md §7)."""
        r = self.world.bodies[BASE].getRotation()
        return math.atan2(r[5], r[2])

    def full_state(self) -> np.ndarray:
        """x_w = (z, qw, qx, qy, qz | q (17) | v (3), w (3) | dq (17)), 45 values."""
        b = self.world.bodies[BASE]
        return np.array(
            (b.getPosition()[2], *b.getQuaternion(), *(h.getAngle() for h in self.world.joints),
             *b.getLinearVel(), *b.getAngularVel(), *(h.getAngleRate() for h in self.world.joints))
        )

    def base_and_angles(self) -> np.ndarray:
        """(7 + joints,): the torso's position and quaternion (w, x, y, z), then every hinge
        angle: the whole body's pose in 24 numbers (robot.kinematics.link_poses gives every
        link's from them)."""
        return np.concatenate((*self.base_pose(), self.joint_angles()))

    def body_poses(self) -> np.ndarray:
        """(n_links, 7): position and quaternion of every link (for Fig 7 snapshots)."""
        return np.array([(*b.getPosition(), *b.getQuaternion()) for b in self.world.bodies])

    def body_velocities(self) -> np.ndarray:
        """(n_links, 6): linear and angular velocity of every link."""
        return np.array([(*b.getLinearVel(), *b.getAngularVel()) for b in self.world.bodies])

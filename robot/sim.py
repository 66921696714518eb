"""The ODE world of the humanoid: bodies, hinges, contacts, embedded PD and stepping.

The simulator knows nothing of learning. Its hot path is :meth:`Simulator.step_control`: per
0.2 ms physics step it runs collision detection (only pairs that may touch reach the near
callback, thanks to category/collide bits), the explicit PD torque on every joint, one
``dWorldStep`` (or ``dWorldQuickStep``) and the task's per-step reward. Two implementations of
that loop give the same results bit for bit: the compiled one (robot/cloop.c, the default,
``SimConfig(loop="c")``) and the Python one (``loop="python"``, the reference, used with a
one-line warning where the library cannot be built or loaded).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import ode

from robot import cloop
from robot.model import BASE, HUMANOID, Model, Pose

# ODE 0.16's hinge parameter numbers. PyODE's own constants are those of an older ODE (its
# ParamFudgeFactor is 0.16's HiVel): pass the numbers explicitly (docs/ode-bindings.md).
PARAM_LO_STOP = 0
PARAM_HI_STOP = 1
PARAM_FUDGE_FACTOR = 6

STEP_FUNCTIONS = ("step", "quick")
LOOPS = ("c", "python")

#: Ground-contact filter (docs/humanoid-model.md §2): 2nd-order low-pass, f = 10 Hz, Q = 0.8.
CONTACT_FILTER_HZ = 10.0
CONTACT_FILTER_Q = 0.8
CONTACT_THRESHOLD = 0.1


# QuickStep reorders constraints with ODE's one process-wide random generator, which PyODE does
# not expose: reseed it at every reset so an episode depends only on its inputs (resumable runs,
# bit-identical repeats). dWorldStep does not use it.
_LIBODE = ctypes.CDLL(ctypes.util.find_library("ode") or "libode.so.8")
_LIBODE.dRandSetSeed.argtypes = [ctypes.c_ulong]
_LIBODE.dRandSetSeed.restype = None
ODE_RAND_SEED = 0

# PyODE frees a World's ODE bodies with the World, and a Body frees its ODE body again without
# checking; Python's cycle collector may free the World first (a simulator held in any reference
# cycle, e.g. by a caught exception's traceback), which crashes. A retired World is therefore
# kept alive until the next world is built, after its Bodies are gone.
_RETIRED_WORLDS: list[ode.World] = []


class SimulationDiverged(RuntimeError):
    """The physics produced NaN or an absurd velocity; the episode cannot go on."""


@dataclass(frozen=True)
class SimConfig:
    """What the simulator is asked to do; the robot itself is ``model``."""

    step_function: str = "step"  # "step": dWorldStep (SkyAI's, faithful); "quick": QuickStep
    quick_iterations: int = 20
    model: Model = HUMANOID
    #: Static boxes (cx, cy, cz, lx, ly, lz, yaw) added to the world, e.g. maze walls.
    walls: tuple[tuple[float, ...], ...] = ()
    #: Divergence guard: any joint rate [rad/s] or base speed [m/s] beyond these ends the episode.
    max_joint_rate: float = 1e3
    max_base_speed: float = 1e2
    #: The per-physics-step loop: "c" (robot/cloop.c; the Python loop if it cannot be loaded)
    #: or "python" (the reference). Both give bit-identical results.
    loop: str = "c"

    def __post_init__(self) -> None:
        if self.loop not in LOOPS:
            raise ValueError(f"loop={self.loop!r} is unknown; use 'c' or 'python'")
        if self.step_function not in STEP_FUNCTIONS:
            raise ValueError(
                f"step_function={self.step_function!r} is unknown; use 'step' or 'quick'"
            )
        if not isinstance(self.quick_iterations, int) or self.quick_iterations < 1:
            raise ValueError(
                f"quick_iterations={self.quick_iterations!r} must be a positive integer"
            )
        if not self.model.time_step > 0:
            raise ValueError(f"time_step={self.model.time_step!r} must be positive")
        if not self.model.control_step >= self.model.time_step:
            raise ValueError(
                f"control_step={self.model.control_step!r} must be at least time_step"
            )


def quat_to_rot(q: Sequence[float]) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix to a unit quaternion (w, x, y, z), w >= 0."""
    t = r[0, 0] + r[1, 1] + r[2, 2]
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (r[j, i] + r[i, j]) / s
        v[k] = (r[k, i] + r[i, k]) / s
        q = ((r[k, j] - r[j, k]) / s, *v)
    q = np.array(q) / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    w, x, y, z = (float(c) for c in q)
    return w, x, y, z


def axis_angle(axis: Sequence[float], angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix about a unit axis."""
    a = np.asarray(axis, dtype=float)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def forward_kinematics(model: Model, pose: Pose) -> list[tuple[np.ndarray, np.ndarray]]:
    """World (position, rotation) of every link for a whole-body pose.

    Each link's motion from the zero pose is a rigid map p -> R p + t. A positive hinge angle q
    turns the parent by +q about the axis relative to the child, so the child turns by -q about
    the anchor relative to its parent (docs/humanoid-model.md §1.2).
    """
    n = len(model.links)
    maps: list[tuple[np.ndarray, np.ndarray] | None] = [None] * n
    base_zero = np.array(model.links[BASE].pos) + [0.0, 0.0, model.base_height]
    q0 = np.asarray(pose.base_quat, dtype=float)
    r0 = quat_to_rot(q0 / np.linalg.norm(q0))  # SkyAI's lying quaternion has norm 0.99999973
    maps[BASE] = (r0, np.asarray(pose.base_pos) - r0 @ base_zero)
    pending = list(enumerate(model.joints))
    while pending:
        rest = []
        for i, j in pending:
            parent = maps[j.parent]
            if parent is None:
                rest.append((i, j))
                continue
            rp, tp = parent
            a = np.array(j.anchor) + [0.0, 0.0, model.base_height]
            rj = axis_angle(j.axis, -pose.q[i])
            # child map = parent map ∘ (rotation rj about the zero-pose anchor a)
            maps[j.child] = (rp @ rj, rp @ (a - rj @ a) + tp)
        pending = rest
    out = []
    for k, link in enumerate(model.links):
        m = maps[k]
        assert m is not None  # every link hangs from the base
        r, t = m
        p0 = np.array(link.pos) + [0.0, 0.0, model.base_height]
        out.append((r @ p0 + t, r @ quat_to_rot(link.quat)))
    return out


def _contact_filter(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Digital 2nd-order low-pass (bilinear transform of w0^2 / (s^2 + s w0/Q + w0^2))."""
    from scipy import signal

    w0 = 2 * math.pi * CONTACT_FILTER_HZ
    return signal.bilinear([w0 * w0], [1.0, w0 / CONTACT_FILTER_Q, w0 * w0], fs=1.0 / dt)


@dataclass(frozen=True)
class StepReward:
    """A task's per-physics-step reward, for both loops: ``python`` is the closure that adds it
    to ``acc[0]`` (the reference); ``kind`` and ``k`` name the same formula for the compiled
    loop (robot.cloop.REWARD_KINDS), which adds it to ``acc[0]`` itself. Calling it runs the
    Python closure."""

    python: Callable[[], None]
    kind: str
    acc: list[float]
    k: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in cloop.REWARD_KINDS:
            known = ", ".join(cloop.REWARD_KINDS)
            raise ValueError(f"step reward kind={self.kind!r} is unknown; use one of: {known}")

    def __call__(self) -> None:
        self.python()


#: Touch masks kept before the contact filter runs on them (both loops).
TOUCH_LOG_FLUSH = 100_000


@dataclass
class _World:
    """One episode's ODE objects; rebuilt at every reset so episodes are independent."""

    world: ode.World
    space: ode.SimpleSpace
    group: ode.JointGroup
    bodies: list[ode.Body]
    geoms: list[ode.GeomObject]
    joints: list[ode.HingeJoint]
    floor: ode.GeomPlane
    walls: list[ode.GeomBox] = field(default_factory=list)

    def __del__(self) -> None:
        _RETIRED_WORLDS.append(self.world)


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
        self._w: _World | None = None
        self.time = 0.0
        self.physics_steps = 0
        self._counters = [0, 0]
        self.ode_seconds = 0.0  # wall time spent inside the world step function
        self._touch_log: list[int] = []
        self._filter_zi: np.ndarray | None = None
        self.contact_level = np.zeros(self.n_links)
        self._touched_since_mark = np.zeros(self.n_links, dtype=bool)
        self._taus = [0.0] * self.n_joints
        # The compiled loop (None: the Python loop) and its touch-mask buffer.
        self._cloop: cloop.Loop | None = None
        self._touch_buf = np.zeros(0, dtype=np.int64)
        self._touch_n = 0
        #: None, or CPU seconds per phase (robot.cloop.PROFILE_SLOTS) added by the compiled
        #: loop: every phase, or only the world step's if not ``profile_all`` (benchmarks).
        self.profile: np.ndarray | None = None
        self.profile_all = True

    # ---------------------------------------------------------------- building
    def _build(self, wall_boxes: tuple[tuple[float, ...], ...]) -> _World:
        m = self.model
        _RETIRED_WORLDS.clear()
        world = ode.World()
        world.setGravity(m.gravity)
        world.setERP(m.erp)
        world.setCFM(m.cfm)  # before the joints: their stop ERP/CFM copy the world's
        space = ode.SimpleSpace()
        bodies, geoms = [], []
        n = self.n_links
        floor_bit, wall_bit = 1 << n, 1 << (n + 1)
        joined = m.joined_pairs()
        for k, link in enumerate(m.links):
            body = ode.Body(world)
            mass = ode.Mass()
            if link.shape == "box":
                mass.setBox(1000.0, *link.size)
                geom = ode.GeomBox(space, lengths=link.size)
            elif link.shape == "sphere":
                mass.setSphere(1000.0, link.size[0])
                geom = ode.GeomSphere(space, radius=link.size[0])
            else:
                mass.setCappedCylinder(1000.0, link.mass_axis, link.size[0], link.size[1])
                geom = ode.GeomCapsule(space, radius=link.size[0], length=link.size[1])
            mass.adjust(link.mass)
            body.setMass(mass)
            body.setPosition((link.pos[0], link.pos[1], link.pos[2] + m.base_height))
            body.setQuaternion(link.quat)
            geom.setBody(body)
            # Collide with every link not joined by a hinge, with the floor and the walls.
            collide = floor_bit | wall_bit
            for other in range(n):
                if other != k and frozenset((k, other)) not in joined:
                    collide |= 1 << other
            geom.setCategoryBits(1 << k)
            geom.setCollideBits(collide)
            bodies.append(body)
            geoms.append(geom)
        joints = []
        for j in m.joints:
            h = ode.HingeJoint(world)
            h.attach(bodies[j.parent], bodies[j.child])
            h.setAnchor((j.anchor[0], j.anchor[1], j.anchor[2] + m.base_height))
            h.setAxis(j.axis)
            if j.lo is not None:
                h.setParam(PARAM_LO_STOP, j.lo)
                h.setParam(PARAM_HI_STOP, j.hi)
            h.setParam(PARAM_FUDGE_FACTOR, m.fudge_factor)
            joints.append(h)
        floor = ode.GeomPlane(space, (0.0, 0.0, 1.0), 0.0)
        robot_bits = (1 << n) - 1
        floor.setCategoryBits(floor_bit)
        floor.setCollideBits(robot_bits)  # never the walls
        walls = []
        for cx, cy, cz, lx, ly, lz, yaw in wall_boxes:
            w = ode.GeomBox(space, lengths=(lx, ly, lz))
            w.setPosition((cx, cy, cz))
            w.setQuaternion((math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
            w.setCategoryBits(wall_bit)
            w.setCollideBits(robot_bits)
            walls.append(w)
        return _World(world, space, ode.JointGroup(), bodies, geoms, joints, floor, walls)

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
        _LIBODE.dRandSetSeed(ODE_RAND_SEED)
        w = self._w = self._build(self.config.walls if walls is None else walls)
        for body, (p, r) in zip(w.bodies, forward_kinematics(self.model, pose), strict=True):
            body.setPosition(tuple(p))
            body.setQuaternion(rot_to_quat(r))
        self.time = 0.0
        self.physics_steps = 0
        self.ode_seconds = 0.0
        self._filter_zi = None
        self._touch_log.clear()
        self._touch_n = 0
        self.contact_level = np.zeros(self.n_links)
        self._touched_since_mark[:] = False
        self._bind_hot_path(w)

    def _bind_hot_path(self, w: _World) -> None:
        """Pre-bind everything the per-physics-step loop touches (it runs 5000 times per s)."""
        s = self.model.surface
        cfg = self.config
        world, group, floor = w.world, w.group, w.floor
        maxc = s.max_contacts
        mode = ode.ContactBounce | ode.ContactSoftCFM
        mu, bounce, bounce_vel, soft_cfm = s.mu, s.bounce, s.bounce_vel, s.soft_cfm
        if math.isinf(mu):
            mu = ode.Infinity
        collide, contact_joint = ode.collide, ode.ContactJoint
        bit_of = {g: 1 << k for k, g in enumerate(w.geoms)}
        # The near callback mutates this list, never the simulator: a closure referring to the
        # simulator would make a reference cycle through ODE objects, which PyODE cannot
        # collect safely (its JointGroup.__dealloc__ fails after the cycle collector's clear).
        counters = self._counters = [0, 0]  # contact points so far, this step's floor-touch mask

        def near(_: object, g1: ode.GeomObject, g2: ode.GeomObject) -> None:
            contacts = collide(g1, g2)
            if not contacts:
                return
            if len(contacts) > maxc:
                contacts = contacts[:maxc]
            b1, b2 = g1.getBody(), g2.getBody()
            for c in contacts:
                c.setMode(mode)
                c.setMu(mu)
                c.setBounce(bounce)
                c.setBounceVel(bounce_vel)
                c.setSoftCFM(soft_cfm)
                contact_joint(world, group, c).attach(b1, b2)
            counters[0] += len(contacts)
            if g1 is floor:
                counters[1] |= bit_of[g2]
            elif g2 is floor:
                counters[1] |= bit_of[g1]

        self._near = near
        self._space_collide = w.space.collide
        self._world_step = (
            world.step if cfg.step_function == "step" else world.quickStep
        )
        if cfg.step_function == "quick":
            world.setQuickStepNumIterations(cfg.quick_iterations)
        self._group_empty = group.empty
        self._pd_loop = [(h.getAngle, h.getAngleRate, h.addTorque) for h in w.joints]
        if self._cloop is not None:
            self._cloop.close()
            self._cloop = None
        lib = cloop.library() if cfg.loop == "c" else None
        if lib is not None:
            pd = self.model.pd
            self._cloop = cloop.Loop(
                lib, w.space._id(), floor._id(), [g._id() for g in w.geoms],
                [(j.parent, j.child) for j in self.model.joints],
                [pd.kp, pd.kd, pd.tau_max, self.dt, -1.0 if math.isinf(s.mu) else s.mu,
                 s.bounce, s.bounce_vel, s.soft_cfm, cfg.max_joint_rate, cfg.max_base_speed],
                [BASE, int(cfg.step_function == "quick"), maxc, cloop.HYPOT_311],
            )

    @property
    def loop(self) -> str:
        """The loop in use since the last reset: "c" or "python"."""
        return "c" if self._cloop is not None else "python"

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
        if self._cloop is not None:
            self._step_compiled(q_target, n_steps, on_step)
            return
        if isinstance(on_step, StepReward):
            on_step = on_step.python
        pd = self.model.pd
        kp, kd, tau_max = pd.kp, pd.kd, pd.tau_max
        loop = tuple(
            (i, angle, rate, add, float(t))
            for i, ((angle, rate, add), t) in enumerate(zip(self._pd_loop, q_target, strict=True))
        )
        collide, near = self._space_collide, self._near
        step, empty = self._world_step, self._group_empty
        dt = self.dt
        log = self._touch_log
        taus = self._taus
        clock = time.perf_counter
        ode_s = 0.0
        counters = self._counters
        for _ in range(n_steps):
            counters[1] = 0
            collide(None, near)
            for i, angle, angle_rate, add_torque, target in loop:
                tau = kp * (target - angle()) - kd * angle_rate()
                if tau > tau_max:
                    tau = tau_max
                elif tau < -tau_max:
                    tau = -tau_max
                add_torque(tau)
                taus[i] = tau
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

    def _step_compiled(
        self, q_target: Sequence[float], n_steps: int, on_step: Callable[[], None] | None
    ) -> None:
        """step_control on the compiled loop: the same steps, results and checks."""
        if len(q_target) != self.n_joints:
            raise ValueError(f"{len(q_target)} PD targets given, need {self.n_joints}")
        if n_steps <= 0:
            n_steps = 0
        need = self._touch_n + n_steps
        if need > len(self._touch_buf):
            grown = np.zeros(max(need, TOUCH_LOG_FLUSH + 1024), dtype=np.int64)
            grown[: self._touch_n] = self._touch_buf[: self._touch_n]
            self._touch_buf = grown
        loop = self._cloop
        assert loop is not None  # step_control calls this only on the compiled loop
        if isinstance(on_step, StepReward) or on_step is None:
            kind = 0 if on_step is None else cloop.REWARD_KINDS[on_step.kind]
            reward = on_step if kind else None  # the compiled loop adds it to reward.acc[0]
            code, total, ode_s = loop.run(q_target, n_steps, kind,
                                          0.0 if reward is None else reward.k,
                                          0.0 if reward is None else reward.acc[0],
                                          self._touch_buf, self._touch_n, self.profile,
                                          self.profile_all)
            if reward is not None:
                reward.acc[0] = total
            self._touch_n += n_steps
        else:  # any other per-step callable: one compiled step at a time, then the callable
            code, ode_s = cloop.OK, 0.0
            for _ in range(n_steps):
                code, _, dt_ode = loop.run(q_target, 1, 0, 0.0, 0.0, self._touch_buf,
                                           self._touch_n, self.profile, self.profile_all)
                ode_s += dt_ode
                self._touch_n += 1
                on_step()
        self.physics_steps += n_steps
        self.time = self.physics_steps * self.dt
        self.ode_seconds += ode_s
        if self._touch_n > TOUCH_LOG_FLUSH:
            self.update_contact_filter()
        if code != cloop.OK:
            self._check_divergence()  # the same checks in Python, for the same message
            raise SimulationDiverged(f"divergence at t={self.time:.4f} s")  # unreachable

    @property
    def contact_points(self) -> int:
        """Contact points created since the reset, summed over physics steps."""
        if self._cloop is not None:
            return self._cloop.contacts
        return self._counters[0]

    def last_torques(self) -> np.ndarray:
        """The 17 PD torques applied in the last physics step (clipped to ±tau_max)."""
        if self._cloop is not None:
            return self._cloop.taus.copy()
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
        if self._touch_n:
            masks = self._touch_buf[: self._touch_n]
        elif self._touch_log:
            masks = np.asarray(self._touch_log, dtype=np.int64)
            self._touch_log.clear()
        else:
            return self.contact_level
        from scipy import signal

        if self._filter_ba is None:
            self._filter_ba = _contact_filter(self.dt)
        b, a = self._filter_ba
        if self._filter_zi is None:
            # reset at the episode's first step, pre-run to steady state on that step's flags
            zi0 = signal.lfilter_zi(b, a)
            first = ((masks[0] >> np.arange(self.n_links)) & 1).astype(float)
            self._filter_zi = zi0[:, None] * first[None, :]
        if self._touch_n:  # the compiled loop's masks: the same filter in C (robot/cloop.c)
            assert self._cloop is not None
            self._touch_n = 0
            self.contact_level = self._cloop.contact_filter(
                b / a[0], a / a[0], masks, self._filter_zi, CONTACT_THRESHOLD,
                self.contact_level, self._touched_since_mark)
            return self.contact_level
        flags = ((masks[:, None] >> np.arange(self.n_links)) & 1).astype(float)
        y, self._filter_zi = signal.lfilter(b, a, flags, axis=0, zi=self._filter_zi)
        self.contact_level = y[-1]
        self._touched_since_mark |= (y > CONTACT_THRESHOLD).any(axis=0)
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
    def world(self) -> _World:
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

    def body_poses(self) -> np.ndarray:
        """(n_links, 7): position and quaternion of every link (for Fig 7 snapshots)."""
        return np.array([(*b.getPosition(), *b.getQuaternion()) for b in self.world.bodies])

    def body_velocities(self) -> np.ndarray:
        """(n_links, 6): linear and angular velocity of every link."""
        return np.array([(*b.getLinearVel(), *b.getAngularVel()) for b in self.world.bodies])

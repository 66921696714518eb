"""Foundation tests of the humanoid on the real ODE engine (PyODE, ODE 0.16): model figures,
PD control, joint stops, poses, determinism, self-collision, contact sensing, DoF maps, errors
and ``lsf robot info``.

The figures come from docs/humanoid-model.md (§1–5) and docs/algorithms.md (§2,
§6.4, A6, A7); each test states what a user relies on. Simulations are short (the whole file
runs in well under a minute on 2 shared cores); the 5 s lying hold is shared by a module fixture.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import subprocess
import sys
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import ode
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from lsf_cli.main import cli
from robot.dof import FREEING_DIRECTIONS, all_configs, dof_config, freeing
from robot.kinematics import link_poses, quat_to_rot
from robot.model import BASE, HEAD, HUMANOID, Pose
from robot.sim import SimConfig, SimulationDiverged, Simulator
from robot.world import PARAM_FUDGE_FACTOR, PARAM_HI_STOP, PARAM_LO_STOP

MakeSim = Callable[..., Simulator]
M = HUMANOID
N_J = M.n_joints
STEPS = M.steps_per_control  # 25 physics steps = 5 ms
TAU_MAX = 1.029
LYING = M.pose("lying")
STANDING = M.pose("standing")
Q_LYING = np.array(LYING.q)
Q_STANDING = np.array(STANDING.q)
LIMITED = np.array([j.lo is not None for j in M.joints])
LO = np.array([-math.pi if j.lo is None else j.lo for j in M.joints])
HI = np.array([math.pi if j.hi is None else j.hi for j in M.joints])
DOFS = (3, 4, 5, 6, 7, 16)
HYP = settings(max_examples=200, deadline=None, database=None)
#: C_X^# per configuration (the freeing tests use it for every sample).
PINV_CX = {d: np.linalg.pinv(dof_config(d).C_X) for d in DOFS}


def overshoot(q: np.ndarray) -> float:
    """How far the limited joints are beyond their stops (0 when all are inside)."""
    return float(max(0.0, np.max(np.maximum(q - HI, LO - q)[LIMITED])))


def hold(sim: Simulator, q: np.ndarray, seconds: float) -> None:
    sim.step_control(q, round(seconds / M.time_step))


# ------------------------------------------------------------------ shared simulations


@dataclass
class LyingHold:
    contacts_at_02s: np.ndarray
    max_base_move: float
    max_overshoot: float
    final_base_speed: float
    final_max_joint_rate: float


@pytest.fixture(scope="module")
def lying_hold(make_module_sim: MakeSim) -> LyingHold:
    """Lying pose with PD holding its own joint angles for 5 s, checked every control step."""
    sim = make_module_sim(pose="lying")
    p0 = sim.base_pose()[0]
    contacts = np.zeros(0, dtype=bool)
    move = over = 0.0
    for k in range(round(5.0 / M.control_step)):
        sim.step_control(Q_LYING, STEPS)
        move = max(move, float(np.linalg.norm(sim.base_pose()[0] - p0)))
        over = max(over, overshoot(sim.joint_angles()))
        if k + 1 == round(0.2 / M.control_step):
            contacts = sim.ground_contacts()
    v, _ = sim.base_velocity()
    return LyingHold(
        contacts, move, over, float(np.linalg.norm(v)), float(np.abs(sim.joint_rates()).max())
    )


@pytest.fixture(scope="module")
def standing_02s(make_module_sim: MakeSim) -> Simulator:
    """Standing pose held by PD for 0.2 s."""
    sim = make_module_sim(pose="standing")
    hold(sim, Q_STANDING, 0.2)
    return sim


# ------------------------------------------------------------------ 1, 2: model figures


def test_total_mass_of_ode_bodies_is_1200_g(make_sim: MakeSim) -> None:
    sim = make_sim(pose="standing")
    masses = [b.getMass().mass for b in sim.bodies]
    assert len(masses) == 18
    assert abs(sum(masses) - 1.200) <= 0.001
    # each body carries its own link's mass (not just the right total)
    np.testing.assert_allclose(masses, [link.mass for link in M.links], rtol=1e-12)


def test_standing_head_top_height_is_0328_m(make_sim: MakeSim) -> None:
    sim = make_sim(pose="standing")
    head = sim.bodies[HEAD]
    z_top = head.getPosition()[2] + 0.5 * M.links[HEAD].size[2]
    assert abs(z_top - 0.328) <= 0.002
    assert abs(z_top - 0.32807) < 1e-6  # docs/humanoid-model.md §1.3, exact
    # feet bottoms on the floor: the standing pose is not floating nor sunk
    for foot in (12, 17):
        z_bottom = sim.bodies[foot].getPosition()[2] - 0.5 * M.links[foot].size[2]
        assert abs(z_bottom) < 1e-9


# ------------------------------------------------------------------ 3, 4: PD control


def test_torque_never_exceeds_limit_and_saturates(make_sim: MakeSim) -> None:
    """Targets alternating between the joint limits every 4 control steps; the torques of every
    physics step are the clipped PD law, never beyond ±1.029 Nm, and they do saturate."""
    sim = make_sim(pose="lying")
    pd = M.pd
    assert pd.tau_max == pytest.approx(TAU_MAX, abs=1e-12)
    saturated = inside = 0
    for k in range(100):  # 0.5 s
        up = (k // 4) % 2 == 1
        target = np.where(LIMITED, HI if up else LO, 3.0 if up else -3.0)
        for _ in range(STEPS):
            q, dq = sim.joint_angles(), sim.joint_rates()
            sim.step_control(target, 1)
            tau = sim.last_torques()
            assert tau.shape == (N_J,)
            assert np.all(np.abs(tau) <= TAU_MAX + 1e-12), tau
            expected = np.clip(pd.kp * (target - q) - pd.kd * dq, -pd.tau_max, pd.tau_max)
            np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-12)
            saturated += int(np.sum(np.abs(np.abs(tau) - TAU_MAX) <= 1e-12))
            inside += int(np.sum(np.abs(tau) < TAU_MAX - 1e-6))
    assert saturated > 0, "the violent targets never saturated the torque: test is vacuous"
    assert inside > 0


@pytest.mark.parametrize(("joint", "delta"), [(0, 0.3), (3, -0.3)], ids=["neck", "L_elbow"])
def test_pd_reaches_held_target_within_half_a_second(
    make_sim: MakeSim, joint: int, delta: float
) -> None:
    sim = make_sim(pose="standing")
    target = Q_STANDING.copy()
    target[joint] += delta
    assert abs(sim.joint_angles()[joint] - target[joint]) > 0.25
    reached_at = None
    for _ in range(round(0.5 / M.control_step)):
        sim.step_control(target, STEPS)
        err = abs(sim.joint_angles()[joint] - target[joint])
        if reached_at is None and err < 0.05:
            reached_at = sim.time
    assert reached_at is not None and reached_at <= 0.5 + 1e-9
    assert err < 0.05, "reached the target but did not stay there"


# ------------------------------------------------------------------ 5, 13: resting poses


def test_lying_pose_stays_at_rest_for_5_s(lying_hold: LyingHold) -> None:
    assert lying_hold.max_base_move < 0.005
    assert lying_hold.max_overshoot <= 0.02
    assert lying_hold.final_base_speed < 1e-3
    assert lying_hold.final_max_joint_rate < 0.05


def test_ground_contacts_lying(lying_hold: LyingHold) -> None:
    c = lying_hold.contacts_at_02s
    assert c.shape == (18,)
    assert c[HEAD] and c[4] and c[7], "head and forearms rest on the floor"
    assert not c[BASE], "the torso is ~10 mm above the floor"


def test_ground_contacts_standing_feet_only(standing_02s: Simulator) -> None:
    c = standing_02s.ground_contacts()
    assert sorted(np.flatnonzero(c)) == [12, 17]


# ------------------------------------------------------------------ 6: determinism


def _contact_rich_motion(sim: Simulator, n_control: int = 60) -> None:
    """From lying: arms swing down and knees unbend, alternating every 10 control steps."""
    sim.reset("lying")
    for k in range(n_control):
        target = Q_LYING.copy()
        if (k // 10) % 2:
            target[[1, 4]] -= 1.0
            target[[9, 14]] += 0.5
        sim.step_control(target, STEPS)


@pytest.fixture(scope="module")
def step_run(make_module_sim: MakeSim) -> tuple[np.ndarray, np.ndarray, int]:
    sim = make_module_sim(SimConfig(step_function="step"))
    _contact_rich_motion(sim)
    return sim.full_state(), sim.body_poses(), sim.contact_points


def assert_bit_identical(a: np.ndarray, b: np.ndarray, what: str) -> None:
    assert a.shape == b.shape
    assert np.array_equal(a, b), f"{what} differ: max |diff| {np.max(np.abs(a - b)):.3g}"


@pytest.mark.parametrize("step_function", ["step", "quick"])
def test_same_inputs_give_bit_identical_states(make_sim: MakeSim, step_function: str) -> None:
    """Two fresh simulators, then the first one reset, all fed the same inputs, end in the same
    state to the last bit (episodes can be replayed; a seed fixes a whole run)."""
    cfg = SimConfig(step_function=step_function)
    a, b = make_sim(cfg), make_sim(cfg)
    _contact_rich_motion(a)
    _contact_rich_motion(b)
    assert a.contact_points > 0
    assert_bit_identical(a.full_state(), b.full_state(), "full states of two simulators")
    assert_bit_identical(a.body_poses(), b.body_poses(), "body poses of two simulators")
    assert a.contact_points == b.contact_points
    first = a.full_state(), a.body_poses()
    _contact_rich_motion(a)  # the same simulator after reset()
    assert_bit_identical(a.full_state(), first[0], "full states before/after reset()")
    assert_bit_identical(a.body_poses(), first[1], "body poses before/after reset()")


def test_step_and_quick_give_different_trajectories(
    make_sim: MakeSim, step_run: tuple[np.ndarray, np.ndarray, int]
) -> None:
    quick = make_sim(SimConfig(step_function="quick"))
    _contact_rich_motion(quick)
    x_step, poses_step, contacts_step = step_run
    assert contacts_step > 0 and quick.contact_points > 0
    assert np.all(np.isfinite(quick.full_state()))
    # a real difference in the motion, not a last-digit one
    assert np.max(np.abs(quick.body_poses() - poses_step)) > 1e-6
    assert not np.array_equal(quick.full_state(), x_step)


# ------------------------------------------------------------------ 7, 8: hinges and poses


def test_hinge_parameters_read_back(make_sim: MakeSim) -> None:
    sim = make_sim(pose="standing")
    assert (PARAM_LO_STOP, PARAM_HI_STOP, PARAM_FUDGE_FACTOR) == (0, 1, 6)  # ODE 0.16 numbers
    hinges = sim._w.joints
    assert len(hinges) == N_J
    for h, j in zip(hinges, M.joints, strict=True):
        assert h.getParam(6) == pytest.approx(0.8, abs=1e-12)  # ODE 0.16's dParamFudgeFactor
        if j.lo is None:
            assert h.getParam(PARAM_LO_STOP) == -math.inf
            assert h.getParam(PARAM_HI_STOP) == math.inf
        else:
            assert h.getParam(0) == pytest.approx(j.lo, abs=1e-12)
            assert h.getParam(1) == pytest.approx(j.hi, abs=1e-12)


def test_joint_driven_beyond_its_stop_stays_at_it(make_sim: MakeSim) -> None:
    """Neck to +pi (stop +pi/2), left elbow to -pi (stop -pi/2), right knee to +1 (stop pi/18),
    standing, for 0.5 s: the stops hold them (the PD torque saturates against them)."""
    sim = make_sim(pose="standing")
    target = Q_STANDING.copy()
    driven = {0: M.joints[0].hi, 3: M.joints[3].lo, 14: M.joints[14].hi}
    target[0], target[3], target[14] = math.pi, -math.pi, 1.0
    worst = 0.0
    for _ in range(100):
        sim.step_control(target, STEPS)
        worst = max(worst, overshoot(sim.joint_angles()))
    assert worst <= 0.05
    q = sim.joint_angles()
    for joint, stop in driven.items():
        assert abs(q[joint] - stop) <= 0.05, (M.joints[joint].name, q[joint], stop)
        assert abs(sim.last_torques()[joint]) == pytest.approx(TAU_MAX, abs=1e-12)


def test_lying_pose_reads_back(make_sim: MakeSim) -> None:
    sim = make_sim(pose="lying")
    np.testing.assert_allclose(sim.joint_angles(), LYING.q, rtol=0, atol=1e-6)
    pos, quat = sim.base_pose()
    np.testing.assert_allclose(pos, LYING.base_pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(quat, LYING.base_quat, rtol=0, atol=1e-6)
    np.testing.assert_allclose(sim.joint_rates(), 0.0, atol=1e-12)
    assert sim.time == 0.0


def test_pose_with_non_unit_quaternion_is_imposed_exactly(make_sim: MakeSim) -> None:
    """The lying quaternion of lying.agent has norm 0.99999973. Imposing it must give the
    pose's joint angles to rounding, as the same pose with the normalized quaternion does
    (4e-16). forward_kinematics builds the base rotation from the raw quaternion, a matrix that
    is not orthogonal, which puts 7e-7 rad of error into the hinge angles."""
    qn = np.array(LYING.base_quat) / np.linalg.norm(LYING.base_quat)
    normalized = make_sim(pose=Pose("lying_unit", LYING.base_pos, tuple(qn), LYING.q))
    np.testing.assert_allclose(normalized.joint_angles(), LYING.q, rtol=0, atol=1e-12)
    sim = make_sim(pose="lying")
    np.testing.assert_allclose(sim.base_pose()[1], qn, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.joint_angles(), LYING.q, rtol=0, atol=1e-9)


def test_link_poses_from_torso_and_hinge_angles_match_odes_own(make_sim: MakeSim) -> None:
    """What runs record (24 numbers per frame) gives every link's pose back: over 4 s of
    random PD targets, forward kinematics of the torso pose and the hinge angles is within
    0.1 mm and 1e-3 (rotation entries) of ODE's own link poses (its joints are soft)."""
    sim = make_sim(pose="lying")
    rng = np.random.default_rng(0)
    compact, links = [], []
    for _ in range(80):
        sim.step_control(rng.uniform(-1.2, 1.2, 17), 250)
        compact.append(sim.base_and_angles())
        links.append(sim.body_poses())
    got, want = link_poses(HUMANOID, np.array(compact)), np.array(links)
    assert got.shape == want.shape == (80, len(HUMANOID.links), 7)
    assert np.max(np.linalg.norm(got[..., :3] - want[..., :3], axis=-1)) < 1e-4
    rot = np.vectorize(lambda i, k: np.max(np.abs(quat_to_rot(got[i, k, 3:])
                                                  - quat_to_rot(want[i, k, 3:]))))
    assert np.max(rot(*np.indices(got.shape[:2]))) < 1e-3
    assert np.max(np.linalg.norm(want[..., :3] - want[:1, :, :3], axis=-1)) > 0.05  # it moved


# ------------------------------------------------------------------ 9: self-collision


def test_collision_bits_match_joined_pairs(make_sim: MakeSim) -> None:
    sim = make_sim(pose="standing")
    geoms = sim._w.geoms
    floor = sim._w.floor
    joined = M.joined_pairs()
    assert len(joined) == N_J
    cat = [g.getCategoryBits() for g in geoms]
    col = [g.getCollideBits() for g in geoms]
    n = len(geoms)
    for a in range(n):
        for b in range(a + 1, n):
            ab, ba = bool(cat[a] & col[b]), bool(cat[b] & col[a])
            if frozenset((a, b)) in joined:
                assert not ab and not ba, f"hinge-joined links {a}, {b} would collide"
            else:
                assert ab and ba, f"links {a}, {b} would not collide"
    for k in range(n):
        assert floor.getCategoryBits() & col[k] and cat[k] & floor.getCollideBits(), k


def test_self_collision_acts_and_joined_pairs_do_not_touch(make_sim: MakeSim) -> None:
    """In free fall (no floor contact), the zero pose has overlapping hinge-joined pairs (hip
    sphere/torso, ankle sphere/foot) but creates no contact; rolling the arms inward then
    brings the forearms onto the hip spheres, which creates contacts and blocks the rolls."""
    air = Pose("air", (0.0, 0.0, 0.8), (1.0, 0.0, 0.0, 0.0), (0.0,) * N_J)
    sim = make_sim(pose=air)
    w = sim._w
    assert ode.collide(w.geoms[0], w.geoms[8]), "hip sphere overlaps the torso (joined pair)"
    assert ode.collide(w.geoms[11], w.geoms[12]), "ankle sphere overlaps the foot (joined pair)"
    hold(sim, Q_STANDING, 0.05)
    assert sim.contact_points == 0
    target = Q_STANDING.copy()
    target[2], target[5] = M.joints[2].hi, M.joints[5].lo  # +pi/12, -pi/12: arms inward
    for _ in range(20):  # 0.1 s
        sim.step_control(target, STEPS)
        assert not any(ode.collide(w.floor, g) for g in w.geoms), "touched the floor"
        assert not sim.ground_contacts().any()
    assert sim.contact_points > 0
    q = sim.joint_angles()
    assert q[2] < target[2] - 0.05 and q[5] > target[5] + 0.05, "the rolls were not blocked"


# ------------------------------------------------------------------ 10: DoF configurations

#: docs/algorithms.md §2, docs/humanoid-model.md §4, transcribed independently: joint -> (dim, sign)
SPEC_COUPLING: dict[int, dict[int, tuple[int, int]]] = {
    3: {1: (0, 1), 3: (0, 1), 4: (0, 1), 6: (0, 1), 8: (1, 1), 13: (1, 1),
        9: (2, 1), 14: (2, 1), 10: (2, -1), 15: (2, -1)},
    4: {1: (0, 1), 3: (0, 1), 4: (1, 1), 6: (1, 1), 8: (2, 1), 9: (2, -1), 10: (2, 1),
        13: (3, 1), 14: (3, -1), 15: (3, 1)},
    5: {1: (0, 1), 4: (0, 1), 3: (1, 1), 6: (1, 1), 8: (2, 1), 13: (2, 1), 9: (3, 1),
        14: (3, 1), 10: (4, 1), 15: (4, 1)},
    6: {1: (0, 1), 4: (0, 1), 3: (1, 1), 6: (1, 1), 7: (2, 1), 12: (2, -1), 8: (3, 1),
        13: (3, 1), 9: (4, 1), 14: (4, 1), 10: (5, 1), 15: (5, 1)},
    7: {1: (0, 1), 4: (0, 1), 2: (1, 1), 5: (1, -1), 3: (2, 1), 6: (2, 1), 7: (3, 1),
        12: (3, -1), 8: (4, 1), 13: (4, 1), 9: (5, 1), 14: (5, 1), 10: (6, 1), 15: (6, 1)},
    16: {j: (j - 1, 1) for j in range(1, 17)},
}


@pytest.mark.parametrize("d", DOFS)
def test_dof_coupling_matrix(d: int) -> None:
    cfg = dof_config(d)
    c = cfg.C_U
    assert cfg.d == d and c.shape == (N_J, d)
    assert set(np.unique(c)) <= {-1.0, 0.0, 1.0}
    assert not c[0].any(), "the neck is never driven"
    np.testing.assert_allclose(np.linalg.pinv(c) @ c, np.eye(d), rtol=0, atol=1e-12)
    expected = np.zeros((N_J, d))
    for joint, (dim, sign) in SPEC_COUPLING[d].items():
        expected[joint, dim] = sign
    assert np.array_equal(c, expected)
    assert cfg.state_dim == 11 + 2 * d
    assert cfg.C_X.shape == (11 + 2 * d, 45)
    assert cfg.cp == slice(5, 5 + d) and cfg.cd == slice(11 + d, 11 + 2 * d)


@HYP
@given(d=st.sampled_from(DOFS), data=st.data())
def test_from_full_reads_back_commanded_joint_block(d: int, data: st.DataObject) -> None:
    cfg = dof_config(d)
    floats = st.floats(-3.2, 3.2, allow_nan=False)
    u = np.array(data.draw(st.lists(floats, min_size=d, max_size=d)))
    du = np.array(data.draw(st.lists(floats, min_size=d, max_size=d)))
    base = np.array(data.draw(st.lists(floats, min_size=5, max_size=5)))
    vel = np.array(data.draw(st.lists(floats, min_size=6, max_size=6)))
    x_w = np.concatenate([base, cfg.to_full(u), vel, cfg.to_full(du)])
    assert x_w.shape == (45,)
    x = cfg.from_full(x_w)
    assert x.shape == (cfg.state_dim,)
    np.testing.assert_allclose(x[cfg.cp], u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x[cfg.cd], du, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x[:5], base, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x[5 + d : 11 + d], vel, rtol=0, atol=1e-12)


def test_lying_pose_is_a_5dof_command_and_reads_back(make_sim: MakeSim) -> None:
    """The lying pose is symmetric: it is C_U u for the 5-DoF u of its left joints, and the
    simulator's full state maps back to that u."""
    cfg = dof_config(5)
    u = Q_LYING[list(cfg.state_joints)]
    assert np.array_equal(cfg.to_full(u), Q_LYING)
    sim = make_sim(pose="lying")
    np.testing.assert_allclose(cfg.from_full(sim.full_state())[cfg.cp], u, rtol=0, atol=1e-6)


def test_freeing_directions_are_the_exact_inclusions() -> None:
    assert set(FREEING_DIRECTIONS) == {(3, 5), (5, 6), (5, 7), (6, 7), (4, 16), (7, 16)}
    for src, dst in FREEING_DIRECTIONS:
        cs, ct = dof_config(src).C_U, dof_config(dst).C_U
        np.testing.assert_allclose(ct @ np.linalg.pinv(ct) @ cs, cs, atol=1e-12)
    # 3 -> 4 is not an inclusion (the leg couplings differ), and freeing refuses it
    c3, c4 = dof_config(3).C_U, dof_config(4).C_U
    assert np.abs(c4 @ np.linalg.pinv(c4) @ c3 - c3).max() > 0.1
    with pytest.raises(ValueError, match="3->4"):
        freeing(3, 4)


@HYP
@given(direction=st.sampled_from(FREEING_DIRECTIONS), data=st.data())
def test_freeing_maps_commands_and_states_consistently(
    direction: tuple[int, int], data: st.DataObject
) -> None:
    src, dst = direction
    s, t = dof_config(src), dof_config(dst)
    d_u, d_x = freeing(src, dst)
    assert d_u.shape == (dst, src) and d_x.shape == (t.state_dim, s.state_dim)
    floats = st.floats(-10.0, 10.0, allow_nan=False)
    u = np.array(data.draw(st.lists(floats, min_size=src, max_size=src)))
    x = np.array(data.draw(st.lists(floats, min_size=s.state_dim, max_size=s.state_dim)))
    np.testing.assert_allclose(t.C_U @ d_u @ u, s.C_U @ u, rtol=0, atol=1e-10)
    np.testing.assert_allclose(
        PINV_CX[dst] @ d_x @ x, PINV_CX[src] @ x, rtol=0, atol=1e-10
    )


def test_freeing_many_random_commands() -> None:
    rng = np.random.default_rng(0)
    for src, dst in FREEING_DIRECTIONS:
        s, t = dof_config(src), dof_config(dst)
        d_u, d_x = freeing(src, dst)
        u = rng.uniform(-3.2, 3.2, size=(src, 1000))
        x = rng.uniform(-3.2, 3.2, size=(s.state_dim, 1000))
        np.testing.assert_allclose(t.C_U @ d_u @ u, s.C_U @ u, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            PINV_CX[dst] @ d_x @ x, PINV_CX[src] @ x, rtol=0, atol=1e-12
        )
        # the state map's joint blocks are D_U (A6): centres and wire targets stay consistent
        np.testing.assert_allclose(d_x[t.cp, s.cp], d_u, atol=1e-12)
        np.testing.assert_allclose(d_x[t.cd, s.cd], d_u, atol=1e-12)


# ------------------------------------------------------------------ 11: bad configuration


def test_unknown_step_function_is_rejected() -> None:
    with pytest.raises(ValueError, match="fast"):
        SimConfig(step_function="fast")


@pytest.mark.parametrize("dt", [-0.001, 0.0])
def test_non_positive_time_step_is_rejected(dt: float) -> None:
    model = dataclasses.replace(HUMANOID, time_step=dt)
    with pytest.raises(ValueError, match="time_step") as err:
        SimConfig(model=model)
    assert repr(dt) in str(err.value)


def test_unknown_dof_config_is_rejected() -> None:
    with pytest.raises(ValueError, match="8"):
        dof_config(8)


def test_unknown_pose_is_rejected(make_sim: MakeSim) -> None:
    with pytest.raises(ValueError, match="sitting"):
        HUMANOID.pose("sitting")
    sim = make_sim()
    with pytest.raises(ValueError, match="sitting"):
        sim.reset("sitting")


# ------------------------------------------------------------------ 12: divergence guard


def _assert_works_after_reset(sim: Simulator) -> None:
    sim.reset("lying")
    assert sim.time == 0.0
    hold(sim, Q_LYING, 0.05)
    assert np.all(np.isfinite(sim.full_state()))
    assert np.linalg.norm(sim.base_pose()[0] - LYING.base_pos) < 1e-3


def test_exploding_velocity_raises_simulation_diverged(make_sim: MakeSim) -> None:
    sim = make_sim(pose="lying")
    sim.bodies[BASE].setLinearVel((1e6, 0.0, 0.0))
    # (no ``as excinfo``: it would put the simulator in a frame <-> traceback cycle; conftest)
    with pytest.raises(SimulationDiverged, match=r"(beyond|NaN).* at t=0\.\d+ s"):
        sim.step_control(Q_LYING, STEPS)
    _assert_works_after_reset(sim)


def test_divergence_guard_threshold_is_configurable(make_sim: MakeSim) -> None:
    sim = make_sim(SimConfig(max_joint_rate=1e-3), pose="standing")
    target = Q_STANDING.copy()
    target[0] = 0.3
    with pytest.raises(SimulationDiverged, match="joint rate"):
        sim.step_control(target, STEPS)
    _assert_works_after_reset(sim)


# ------------------------------------------------------------------ lifetime


def test_dropped_simulator_is_freed_without_cyclic_gc() -> None:
    """A dropped simulator is freed at once by reference counting: no cycle through its ODE
    objects is left to the cyclic collector (which PyODE does not survive, see below)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        sim = Simulator()
        sim.reset("lying")
        sim.step_control(Q_LYING, STEPS)
        ref = weakref.ref(sim)
        del sim
        assert ref() is None, "a dropped Simulator is kept alive by a reference cycle"
    finally:
        if enabled:
            gc.enable()


_GARBAGE_CYCLE_SCRIPT = """
import gc
from robot.model import HUMANOID
from robot.sim import SimulationDiverged, Simulator

def diverge_and_keep_the_error():
    sim = Simulator()
    sim.reset("lying")
    sim.bodies[0].setLinearVel((1e6, 0.0, 0.0))
    try:
        sim.step_control(HUMANOID.pose("lying").q, 25)
    except SimulationDiverged as e:
        error = e  # traceback -> this frame -> error: a cycle that holds the simulator

for _ in range(5):
    diverge_and_keep_the_error()
    gc.collect()
print("survived")
"""


def test_simulator_in_a_garbage_cycle_does_not_crash() -> None:
    """Keeping a caught SimulationDiverged (or any cycle that reaches a simulator) must not
    crash the interpreter. PyODE's Body.__dealloc__ calls dBodyDestroy unconditionally and
    World.__dealloc__ calls dWorldDestroy; the cyclic collector clears Body.world first, so the
    World can go before its Bodies (use-after-free, segfault). Run in a subprocess."""
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-c", _GARBAGE_CYCLE_SCRIPT],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0 and "survived" in proc.stdout, (
        f"exit code {proc.returncode}; stderr tail: {proc.stderr[-300:]}"
    )


# ------------------------------------------------------------------ 14: CLI


def test_cli_robot_info_json() -> None:
    result = CliRunner().invoke(cli, ["robot", "info", "--json"])
    assert result.exit_code == 0, result.output
    facts = json.loads(result.output)
    assert facts["total_mass_kg"] == pytest.approx(1.2, abs=1e-3)
    assert facts["head_top_height_m"] == pytest.approx(0.328, abs=2e-3)
    assert facts["torque_limit_Nm"] == pytest.approx(TAU_MAX, abs=1e-9)
    assert facts["time_step_s"] == 0.0002
    joints = facts["joints"]
    assert len(joints) == N_J
    for entry, j in zip(joints, M.joints, strict=True):
        assert entry["name"] == j.name
        assert entry["axis"] == list(j.axis)
        assert entry["lo"] == pytest.approx(-math.pi if j.lo is None else j.lo)
        assert entry["hi"] == pytest.approx(math.pi if j.hi is None else j.hi)
    configs = facts["dof_configs"]
    assert len(configs) == 6
    assert [c["d"] for c in configs] == list(DOFS)
    for entry, cfg in zip(configs, all_configs(), strict=True):
        assert entry["name"] == cfg.name
        c_u = np.array(entry["C_U"])
        assert c_u.shape == (N_J, entry["d"])
        assert np.array_equal(c_u, cfg.C_U)

"""The learners: wire-fitting (docs/algorithms.md §3), Peng's Q(lambda) (§4), Dyna-MG (§5).

Features in the learning tests are small normalised Gaussians (the NGnet form of §1) written
here, so these tests depend on nothing but the learners.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from lsf.learners.approximator import ActionValueApproximator, clip_norm
from lsf.learners.dyna import DynaConfig, DynaMG, FeatureQueue, LinearModels
from lsf.learners.linear import LinearDiscreteAVF
from lsf.learners.qlambda import PengQLambda, QLambdaConfig
from lsf.learners.schedules import alpha_schedule, clamped_exp_schedule, tau_schedule
from lsf.learners.wirefitting import WireFitting

Features = Callable[[np.ndarray], np.ndarray]


def normalised_gaussians(centres: np.ndarray, sigma: float) -> Features:
    """phi(x) = softmax_k(-||x - mu_k||^2 / (2 sigma^2)): NGnet with one isotropic sigma."""
    mu = np.asarray(centres, dtype=float)

    def phi(x: np.ndarray) -> np.ndarray:
        z = np.atleast_1d(np.asarray(x, dtype=float)) - mu
        logit = -0.5 * np.einsum("kd,kd->k", z, z) / sigma**2
        e = np.exp(logit - logit.max())
        return e / e.sum()

    return phi


def random_phi(rng: np.random.Generator, k: int) -> np.ndarray:
    p = rng.random(k) ** 4
    return p / p.sum()


def random_wf(rng: np.random.Generator, k: int = 4, d: int = 2) -> WireFitting:
    """A WF from DCOB with random theta and targets moved off the centres."""
    wf = WireFitting.from_dcob(rng.uniform(-1.0, 1.0, (k, d)), rng.uniform(0.3, 0.6, k))
    wf.theta[...] = rng.normal(size=wf.theta.shape)
    wf.U[:, 1:] += rng.normal(scale=0.1, size=(wf.n_wires, d))
    wf.U[:, 0] += rng.uniform(-0.02, 0.02, wf.n_wires)
    wf.constrain()
    return wf


def npz_round_trip(state: dict[str, np.ndarray], tmp_path: Path) -> dict[str, np.ndarray]:
    path = tmp_path / "state.npz"
    np.savez(path, **state)
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


# ---------------------------------------------------------------------------- schedules
def test_alpha_schedule_equals_hand_values() -> None:
    # SkyAI form (default, A1): max(0.05, 0.3 e^{-0.002 N})
    assert alpha_schedule(0) == pytest.approx(0.3)
    assert alpha_schedule(500) == pytest.approx(0.3 * math.exp(-1.0))
    assert alpha_schedule(1000) == pytest.approx(0.05)  # 0.3 e^-2 = 0.0406 < 0.05
    # the paper's printed min(0.05, 0.3 e^{-0.002 N})
    assert alpha_schedule(0, form="min") == pytest.approx(0.05)
    assert alpha_schedule(1000, form="min") == pytest.approx(0.3 * math.exp(-2.0))


def test_tau_and_dyna_schedules_equal_hand_values() -> None:
    assert tau_schedule(0) == pytest.approx(2.0)
    assert tau_schedule(50) == pytest.approx(2.0 * math.exp(-1.0))
    assert tau_schedule(10, tau0=0.1) == pytest.approx(0.1 * math.exp(-0.2))
    assert clamped_exp_schedule(1500, 0.05, 0.002, 0.005, 0.05) == pytest.approx(0.005)
    dyna = DynaMG(2, 3)
    assert (dyna.alpha_m, dyna.alpha_p) == (pytest.approx(0.05), pytest.approx(0.05))
    dyna.learner.n_episodes = 1500
    assert dyna.alpha_m == pytest.approx(0.05 * math.exp(-0.15))
    assert dyna.alpha_p == pytest.approx(0.005)  # 0.05 e^-3 = 0.0025, clamped


def test_learner_schedules_follow_its_completed_episodes() -> None:
    rng = np.random.default_rng(0)
    learner = PengQLambda(LinearDiscreteAVF(2, 3))
    phi = np.array([0.2, 0.3, 0.5])
    for n in range(3):
        assert learner.alpha == pytest.approx(alpha_schedule(n))
        assert learner.tau == pytest.approx(2.0 * math.exp(-0.02 * n))
        learner.start_episode(phi, rng)
        learner.step(0.0, phi, rng)
        assert learner.n_episodes == n  # counted only at the episode end
        learner.end_episode(1.0, None, terminal=True)
    assert learner.n_episodes == 3


# ---------------------------------------------------------------------------- wire-fitting
def test_from_dcob_wire_layout() -> None:
    centres = np.array([[0.0, 1.0], [2.0, 3.0]])
    wf = WireFitting.from_dcob(centres, np.array([0.5, 0.7]))
    assert wf.theta.shape == (6, 2) and wf.U.shape == (6, 3)
    assert np.all(wf.theta == 0.0)
    for i in range(6):
        k, j = divmod(i, 3)  # wire i = k N_I + j
        assert wf.U[i, 0] == pytest.approx((0.075, 0.15, 0.25)[j])
        np.testing.assert_array_equal(wf.U[i, 1:], centres[k])
        np.testing.assert_array_equal(wf.g_range[i], ((0.05, 0.1), (0.1, 0.2), (0.2, 0.3))[j])
        assert wf.radii[i] == (0.5, 0.7)[k]


def central_differences(wf: WireFitting, phi: np.ndarray, a: np.ndarray, h: float) -> np.ndarray:
    p = wf.params
    fd = np.empty_like(p)
    for t in range(p.size):
        old = p[t]
        p[t] = old + h
        f_plus = wf.q(phi, a)
        p[t] = old - h
        f_minus = wf.q(phi, a)
        p[t] = old
        fd[t] = (f_plus - f_minus) / (2.0 * h)
    return fd


@pytest.mark.parametrize("case", ["free action", "a = U_k, not greedy", "a = U_m, greedy"])
@pytest.mark.parametrize("seed", [0, 1])
def test_wire_fitting_gradient_equals_central_differences(case: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    wf = random_wf(rng)
    phi = random_phi(rng, wf.n_features)
    m = wf.greedy_wire(phi)
    if case == "free action":
        k = None
        a = wf.U[rng.integers(wf.n_wires)] + rng.normal(scale=0.05, size=wf.action_dim)
    else:
        k = m if case.endswith("greedy") else (m + 1) % wf.n_wires
        a = wf.U[k].copy()
    g_theta, g_u = wf.grad_theta_u(phi, a)
    fd = central_differences(wf, phi, a, h=1e-6)
    fd_theta, fd_u = fd[: wf.theta.size], fd[wf.theta.size :].reshape(wf.U.shape)
    for g, f in ((g_theta.ravel(), fd_theta), (g_u.ravel(), fd_u.ravel())):
        assert np.linalg.norm(g - f) < 1e-5 * np.linalg.norm(f)
    if k is not None:  # a = U_k: U_k itself does not move (§3)
        np.testing.assert_array_equal(g_u[k], 0.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_wire_fitting_gradient_with_an_action_metric_equals_central_differences(
    seed: int,
) -> None:
    """LS-freeing gives wire-fitting an action metric M (||a - U_i||_M^2): still exact."""
    rng = np.random.default_rng(seed)
    wf = random_wf(rng)
    a_mat = rng.normal(size=(wf.action_dim, wf.action_dim))
    wf.metric = a_mat @ a_mat.T + 0.5 * np.eye(wf.action_dim)  # symmetric positive definite
    phi = random_phi(rng, wf.n_features)
    a = wf.U[rng.integers(wf.n_wires)] + rng.normal(scale=0.05, size=wf.action_dim)
    g = wf.grad(phi, a)
    fd = central_differences(wf, phi, a, h=1e-6)
    assert np.linalg.norm(g - fd) < 1e-5 * np.linalg.norm(fd)
    restored = WireFitting.from_state_dict(wf.state_dict())
    assert restored.q(phi, a) == wf.q(phi, a)


def test_greedy_action_value_is_v_and_q_never_exceeds_v() -> None:
    rng = np.random.default_rng(3)
    wf = random_wf(rng)
    phi = random_phi(rng, wf.n_features)
    m = wf.greedy_wire(phi)
    a_star, value = wf.greedy(phi)
    np.testing.assert_array_equal(a_star, wf.U[m])
    assert value == wf.value(phi) == wf.wire_values(phi).max()
    # Q is a convex combination of the wire values, so V = max_a Q
    for _ in range(50):
        assert wf.q(phi, rng.normal(size=wf.action_dim)) <= value + 1e-12
    assert wf.q(phi, a_star) <= value + 1e-12
    # with eps -> 0 the interpolator passes through the greedy wire: Q(x, U_m) -> V (§3)
    wf.eps = 1e-12
    assert wf.q(phi, a_star) == pytest.approx(value, abs=1e-8)


def test_constrain_projects_onto_interval_ranges_and_spheres() -> None:
    wf = WireFitting.from_dcob(np.zeros((1, 2)), np.array([0.5]))
    wf.U[0] = (0.01, 0.3, 0.4)  # g below I_R[0], target at distance 0.5 (on the sphere)
    wf.U[1] = (0.5, 3.0, -4.0)  # g above I_R[1], target at distance 5
    wf.U[2] = (0.25, 0.1, 0.0)  # inside both
    wf.constrain()
    np.testing.assert_allclose(wf.U[0], (0.05, 0.3, 0.4))
    np.testing.assert_allclose(wf.U[1], (0.2, 0.3, -0.4))  # pulled back along its direction
    np.testing.assert_allclose(wf.U[2], (0.25, 0.1, 0.0))


def test_constraints_hold_after_every_qlambda_update() -> None:
    rng = np.random.default_rng(4)
    wf = random_wf(rng, k=5, d=3)
    learner = PengQLambda(wf, QLambdaConfig(alpha0=1.0, alpha_min=1.0))
    learner.start_episode(random_phi(rng, 5), rng)
    moved = 0.0
    for _ in range(200):
        before = wf.U.copy()
        learner.step(rng.normal(scale=50.0), random_phi(rng, 5), rng)
        moved += np.abs(wf.U - before).sum()
        g = wf.U[:, 0]
        assert np.all((wf.g_range[:, 0] <= g) & (g <= wf.g_range[:, 1]))
        dist = np.linalg.norm(wf.U[:, 1:] - wf.centres, axis=1)
        assert np.all(dist <= wf.radii * (1 + 1e-12))
    assert moved > 1.0  # the updates did push U around


def test_boltzmann_over_wires_matches_its_probabilities() -> None:
    rng = np.random.default_rng(5)
    wf = random_wf(rng)
    phi = random_phi(rng, wf.n_features)
    tau = 0.5
    q = wf.wire_values(phi)
    p = np.exp((q - q.max()) / tau)
    p /= p.sum()
    np.testing.assert_allclose(wf.boltzmann_probabilities(phi, tau), p)
    n = 10_000
    counts = np.bincount([wf.boltzmann(phi, tau, rng) for _ in range(n)], minlength=wf.n_wires)
    keep = p * n >= 5  # chi-square needs expected counts >= 5; pool the rest
    observed = np.append(counts[keep], counts[~keep].sum())
    expected = np.append(p[keep] * n, p[~keep].sum() * n)
    if expected[-1] == 0:
        observed, expected = observed[:-1], expected[:-1]
    assert stats.chisquare(observed, expected).pvalue > 1e-3
    assert np.all(wf.choose(phi, 1e-9, rng) == wf.U[wf.greedy_wire(phi)])  # tau -> 0: greedy


def test_gradient_is_clipped_and_only_theta_trace_is_clamped() -> None:
    rng = np.random.default_rng(6)
    wf = random_wf(rng)
    wf.theta *= 100.0  # large wire-value differences give a large dQ/dU
    phi = random_phi(rng, wf.n_features)
    a = wf.U[0] + 0.05
    assert np.linalg.norm(wf.grad(phi, a)) > 1.0
    assert np.linalg.norm(clip_norm(wf.grad(phi, a), 1.0)) == pytest.approx(1.0)
    learner = PengQLambda(wf, QLambdaConfig(trace_max=1e-3, lam=1.0, gamma=1.0))
    learner.start_episode(phi, rng)
    assert np.linalg.norm(learner.g_old) <= 1.0 + 1e-12  # GradientMax = 1.0 by default
    for _ in range(30):
        learner.step(0.0, phi, rng)
    theta_trace, u_trace = learner.trace[: wf.theta.size], learner.trace[wf.theta.size :]
    assert np.abs(theta_trace).max() <= 1e-3
    assert np.abs(u_trace).max() > 1e-3  # U's trace is never clamped (§4)
    assert isinstance(wf, ActionValueApproximator)


# ---------------------------------------------------------------------------- Q(lambda) core
def reference_update(
    theta: np.ndarray, e: np.ndarray, prev: tuple[float, float, np.ndarray], r: float, vn: float
) -> tuple[np.ndarray, np.ndarray]:
    """The pseudo-code of docs/algorithms.md §4 with alpha 0.3, gamma 0.9, lam 0.9, TraceMax 1."""
    q_old, v_old, g_old = prev
    d_v, d_q = r + 0.9 * vn - v_old, r + 0.9 * vn - q_old
    theta = theta + 0.3 * d_v * e + 0.3 * d_q * g_old
    e = np.minimum(0.81 * (e + g_old), 1.0)
    return theta, e


def test_qlambda_update_follows_the_pseudo_code() -> None:
    rng = np.random.default_rng(7)
    avf = LinearDiscreteAVF(3, 4, theta=rng.normal(size=(3, 4)))
    learner = PengQLambda(avf, QLambdaConfig(tau0=0.0))  # tau = 0: greedy, deterministic
    phis = [random_phi(rng, 4) for _ in range(5)]
    rewards = [0.5, -1.0, 2.0, 0.3]

    def record(phi: np.ndarray, a: int) -> tuple[float, float, np.ndarray]:
        g = np.zeros((3, 4))
        g[a] = phi
        return float(theta[a] @ phi), float((theta @ phi).max()), g

    theta, e = avf.theta.copy(), np.zeros((3, 4))
    a = learner.start_episode(phis[0], rng)
    assert a == int(np.argmax(theta @ phis[0]))
    prev = record(phis[0], a)
    for t in range(1, 4):
        a = learner.step(rewards[t - 1], phis[t], rng)
        assert a == int(np.argmax(theta @ phis[t]))  # chosen with the pre-update theta
        nxt = record(phis[t], a)
        theta, e = reference_update(theta, e, prev, rewards[t - 1], nxt[1])
        prev = nxt
        np.testing.assert_allclose(avf.theta, theta, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(learner.trace.reshape(3, 4), e, rtol=1e-12, atol=1e-12)
    # a time-out bootstraps from V(x_final) (A9)
    v_final = float((theta @ phis[4]).max())
    theta, _ = reference_update(theta, e, prev, rewards[3], v_final)
    learner.end_episode(rewards[3], phis[4], terminal=False)
    np.testing.assert_allclose(avf.theta, theta, rtol=1e-12, atol=1e-12)


def test_blocked_update_and_skipped_clamp_give_the_whole_vector_bits(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """td_update's block-by-block passes and its clamp skipped below trace_max (bounded |e|)
    give, bit for bit, what one pass per operation over the whole vectors and the clamp at
    every update give (the code before both)."""
    from lsf.learners import qlambda

    rng0 = np.random.default_rng(11)
    k, n_i = 200, 3  # 200 x 600 + 600 x 4 parameters: several blocks and a ragged last one
    centres = rng0.uniform(-1, 1, (k, 3))
    phis = [random_phi(rng0, k) for _ in range(8)]
    rewards = rng0.normal(size=8)

    def run(block: int, slack: float, trace_max: float | None) -> tuple[bytes, bytes]:
        monkeypatch.setattr(qlambda, "TD_BLOCK", block)
        monkeypatch.setattr(qlambda, "_BOUND_SLACK", slack)
        wf = WireFitting.from_dcob(centres, np.full(k, 0.3), ((0.05, 0.1),) * n_i)
        learner = PengQLambda(wf, QLambdaConfig(trace_max=trace_max))
        rng = np.random.default_rng(3)
        learner.start_episode(phis[0], rng)
        for phi, r in zip(phis[1:], rewards, strict=False):
            learner.step(float(r), phi, rng, duration=0.1)
        return wf.params.tobytes(), learner.trace.tobytes()

    assert k * n_i * (k + 4) > 3 * qlambda.TD_BLOCK
    for trace_max in (None, 0.05):  # WF's 1e10 (never reached) and one that clamps
        fast = run(qlambda.TD_BLOCK, qlambda._BOUND_SLACK, trace_max)
        assert fast == run(1 << 40, math.inf, trace_max)  # one block; bound inf: clamp always


def test_terminal_goal_uses_zero_next_value() -> None:
    rng = np.random.default_rng(8)
    phi0, phi1, phi_end = (random_phi(rng, 4) for _ in range(3))
    thetas = {}
    for terminal in (True, False):
        avf = LinearDiscreteAVF(2, 4, theta=np.arange(8.0).reshape(2, 4) / 8)
        learner = PengQLambda(avf, QLambdaConfig(tau0=0.0))
        learner.start_episode(phi0, rng)
        learner.step(1.0, phi1, rng)
        e_plus_g = learner.trace + learner.g_old
        v_end = avf.value(phi_end)
        learner.end_episode(1.0, phi_end, terminal=terminal)
        thetas[terminal] = avf.theta.copy()
    # bootstrapping adds gamma V(x_final) to both TD errors: alpha gamma V (e + g_old)
    np.testing.assert_allclose(
        thetas[False] - thetas[True], (0.3 * 0.9 * v_end * e_plus_g).reshape(2, 4), atol=1e-12
    )


def test_gamma_per_decision_by_default_and_per_second_as_an_option() -> None:
    learner = PengQLambda(LinearDiscreteAVF(2, 2))
    assert learner.discount(3.7) == learner.discount() == 0.9
    timed = PengQLambda(LinearDiscreteAVF(2, 2), QLambdaConfig(gamma_per_second=True, gamma_t0=2))
    assert timed.discount(3.0) == pytest.approx(0.9**1.5)
    with pytest.raises(ValueError, match="gamma_per_second needs the action duration"):
        timed.discount(None)


def test_linear_trace_is_clamped_to_one() -> None:
    rng = np.random.default_rng(9)
    learner = PengQLambda(LinearDiscreteAVF(1, 2), QLambdaConfig(gamma=1.0, lam=1.0))
    phi = np.array([0.9, 0.1])
    learner.start_episode(phi, rng)
    for _ in range(20):
        learner.step(0.0, phi, rng)
    np.testing.assert_allclose(learner.trace, [1.0, 1.0])  # 20 x 0.1 = 2 would exceed it


# A 1-D point that moves towards a target: x' = x + clip(q_trg - x, +-REACH), in [0, 1].
# Reward -(COST + T) per action with duration T = g |x' - x|; the goal x >= GOAL is terminal.
X0, GOAL, REACH, COST, MAX_ACTIONS = 0.05, 0.95, 0.35, 0.5, 30


def point_step(x: float, u: np.ndarray) -> tuple[float, float, bool]:
    g, q_trg = float(u[0]), float(u[1])
    x_next = float(np.clip(x + np.clip(q_trg - x, -REACH, REACH), 0.0, 1.0))
    return x_next, -(COST + g * abs(x_next - x)), x_next >= GOAL


def point_optimum(g_min: float) -> float:
    """ceil((GOAL - X0)/REACH) actions covering GOAL - X0 at the smallest interval factor."""
    n_actions = math.ceil((GOAL - X0) / REACH)
    return -(n_actions * COST + g_min * (GOAL - X0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wf_qlambda_learns_point_task_to_within_10_percent(seed: int) -> None:
    k = 8
    centres = np.linspace(0.0, 1.0, k)[:, None]
    spacing = 1.0 / (k - 1)
    phi = normalised_gaussians(centres, 0.6 * spacing)
    wf = WireFitting.from_dcob(centres, np.full(k, spacing))  # d_k = neighbour distance
    learner = PengQLambda(wf)  # all defaults: gamma = lam = 0.9, tau0 = 2, SkyAI alpha
    rng = np.random.default_rng(seed)
    for _ in range(200):
        x = X0
        u = learner.start_episode(phi(x), rng)
        for t in range(MAX_ACTIONS):
            x, r, goal = point_step(x, u)
            if goal or t == MAX_ACTIONS - 1:
                learner.end_episode(r, phi(x), terminal=goal)
                break
            u = learner.step(r, phi(x), rng)
    x, ret = X0, 0.0
    for _ in range(MAX_ACTIONS):
        x, r, goal = point_step(x, wf.greedy(phi(x))[0])
        ret += r
        if goal:
            break
    optimum = point_optimum(g_min=0.05)
    assert goal and ret >= 1.1 * optimum, (ret, optimum)


def run_episode(
    learner: PengQLambda | DynaMG, rng: np.random.Generator, phis: list[np.ndarray]
) -> list[object]:
    """Feed a fixed feature sequence; returns the chosen actions."""
    actions = [learner.start_episode(phis[0], rng)]
    for t, phi in enumerate(phis[1:-1], start=1):
        actions.append(learner.step(float(np.sin(t)), phi, rng))
    learner.end_episode(1.0, phis[-1], terminal=False)
    return actions


def test_qlambda_state_dict_round_trip_gives_identical_behaviour(tmp_path: Path) -> None:
    rng = np.random.default_rng(10)
    k = 5
    centres = rng.uniform(-1, 1, (k, 2))
    learner = PengQLambda(WireFitting.from_dcob(centres, np.full(k, 0.4)))
    phis = [random_phi(rng, k) for _ in range(8)]
    run_episode(learner, rng, phis)
    learner.start_episode(phis[0], rng)
    learner.step(0.3, phis[1], rng)  # save in the middle of an episode
    state = npz_round_trip(learner.state_dict(), tmp_path)
    copy = PengQLambda(WireFitting.from_dcob(np.zeros((k, 2)), np.ones(k)))
    copy.load_state_dict(state)
    assert copy.n_episodes == 1
    seqs = []
    for lrn in (learner, copy):
        r = np.random.default_rng(11)
        acts = [lrn.step(-0.2, phis[2], r)]
        lrn.end_episode(0.5, phis[3], terminal=False)
        acts += run_episode(lrn, r, phis)
        seqs.append((acts, lrn.approx.params.copy(), lrn.n_episodes))
    for a, b in zip(seqs[0][0], seqs[1][0], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(seqs[0][1], seqs[1][1])
    assert seqs[0][2] == seqs[1][2] == 3
    idle = learner.state_dict()  # between episodes: no trace arrays are kept
    assert "trace" not in idle and idle["n_episodes"].shape == ()


# ---------------------------------------------------------------------------- Dyna-MG
def test_model_update_clips_entries_and_rescales_columns() -> None:
    models = LinearModels(2, 3)
    phi, phi_next = np.array([0.5, 0.5, 0.0]), np.array([0.0, 0.2, 0.8])
    models.update(phi, 1, 2.0, phi_next, alpha_m=0.1)
    np.testing.assert_allclose(models.F[1], 0.1 * np.outer(phi_next, phi))
    np.testing.assert_allclose(models.b[1], 0.1 * 2.0 * phi)
    assert np.all(models.F[0] == 0) and np.all(models.b[0] == 0)
    rng = np.random.default_rng(12)
    for _ in range(300):  # alpha_m = 1 overshoots; entries and column sums stay bounded
        p, q = rng.random(3), rng.random(3) * 2
        models.update(p, 0, 1.0, q, alpha_m=1.0)
        assert np.all((models.F >= 0) & (models.F <= 1))
        assert np.all(models.F.sum(axis=1) <= 1 + 1e-12)
    f_before, b_before = models.F[0].copy(), models.b[0].copy()
    models.update(phi, 0, 3.0, None, alpha_m=0.1)  # terminal: phi' = 0
    expected = np.clip(f_before - 0.1 * np.outer(f_before @ phi, phi), 0, 1)
    np.testing.assert_allclose(models.F[0], expected)
    np.testing.assert_allclose(models.b[0], b_before + 0.1 * (3.0 - b_before @ phi) * phi)


def test_feature_queue_overwrites_and_pops_highest_first() -> None:
    queue = FeatureQueue(4)
    assert queue.pop() is None
    queue.push(np.array([0, 2]), np.array([0.5, 0.1]))
    queue.push(2, 0.9)  # overwrite
    queue.push(3, 0.0)
    assert len(queue) == 3
    assert [queue.pop(), queue.pop(), queue.pop(), queue.pop()] == [2, 0, 3, None]


def test_planning_sweep_backs_up_the_most_probable_predecessors() -> None:
    # 3 BFs, 2 actions: action 0 takes 0 -> 1 (P 0.9) and 2 -> 1 (P 0.2 < P_min);
    # action 1 takes 2 -> 1 (P 0.6).
    dyna = DynaMG(2, 3, DynaConfig(alpha_p=0.5, alpha_p_min=0.5, p_min=0.3, n_planning=5))
    f, b = dyna.models.F, dyna.models.b
    f[0, 1, 0], f[0, 1, 2], f[1, 1, 2] = 0.9, 0.2, 0.6
    b[0, 0], b[1, 2] = 1.0, 2.0
    dyna.theta[...] = [[0.0, 4.0, 0.0], [0.0, 3.0, 1.0]]
    v1 = 4.0  # max_a theta_a(1): phi_hat is P e_1
    dyna.queue.push(1, 1.0)
    assert dyna.plan(n_pops=1) == 1
    d0 = 1.0 + 0.9 * 0.9 * v1 - 0.0  # BF 0 by action 0
    d2 = 2.0 + 0.9 * 0.6 * v1 - 1.0  # BF 2 by action 1 (the most probable one)
    np.testing.assert_allclose(dyna.theta, [[0.5 * d0, 4.0, 0.0], [0.0, 3.0, 1.0 + 0.5 * d2]])
    np.testing.assert_allclose(dyna.queue.priority, [abs(d0 * 0.9), -np.inf, abs(d2 * 0.6)])


def test_dyna_chooses_the_next_action_after_planning() -> None:
    rng = np.random.default_rng(13)
    dyna = DynaMG(3, 4, DynaConfig(alpha_m=0.5, p_min=0.0, n_planning=10))
    dyna.start_episode(random_phi(rng, 4), rng)
    for _ in range(20):
        phi = random_phi(rng, 4)
        a = dyna.step(rng.normal(), phi, rng)
        # Qold, Vold are those of the updated (learned and planned) theta
        assert dyna.learner.q_old == pytest.approx(float(dyna.theta[a] @ phi))
        assert dyna.learner.v_old == pytest.approx(float((dyna.theta @ phi).max()))
    assert np.any(dyna.models.F > 0) and len(dyna.queue) > 0


def test_dyna_learns_the_real_maze_sooner_than_plain_qlambda() -> None:
    """The real maze configuration (MazeConfig, LS-planning's Dyna-MG and Q(λ), the calibrated
    durations) on the surrogate's default kinematic model, seeds of the tuning set
    (docs/maze.md): after 40 episodes Dyna-MG's greedy evaluations reach the goal more often
    than those of the same module without planning, in 2 of 3 evaluations for most seeds."""
    from experiments.config import preset
    from experiments.maze_study.surrogate import DEFAULT_MODEL, SurrogateSettings, run_seed

    config = preset("paper", task="maze")
    settings = SurrogateSettings(episodes=40, eval_every=40, n_eval=3)

    def goals(learner: str) -> list[int]:
        return [run_seed(config, DEFAULT_MODEL, learner, s, settings)["final_eval_goals"]
                for s in (100, 101, 102)]

    dyna, plain = goals("dyna"), goals("qlambda")
    assert sum(dyna) > sum(plain) and sum(g >= 2 for g in dyna) >= 2, (dyna, plain)


def test_dyna_state_dict_round_trip_gives_identical_behaviour(tmp_path: Path) -> None:
    rng = np.random.default_rng(14)
    phis = [random_phi(rng, 4) for _ in range(10)]
    config = DynaConfig(alpha_m=0.5, p_min=0.05)
    dyna = DynaMG(3, 4, config)
    run_episode(dyna, rng, phis)
    dyna.start_episode(phis[0], rng)
    dyna.step(1.0, phis[1], rng)
    state = npz_round_trip(dyna.state_dict(), tmp_path)
    copy = DynaMG(3, 4, config)
    copy.load_state_dict(state)
    results = []
    for d in (dyna, copy):
        r = np.random.default_rng(15)
        acts = [d.step(0.5, phis[2], r)]
        d.end_episode(10.0, None, terminal=True)
        acts += run_episode(d, r, phis)
        results.append((acts, d.theta.copy(), d.models.F.copy(), d.queue.priority.copy()))
    assert results[0][0] == results[1][0]
    for x, y in zip(results[0][1:], results[1][1:], strict=True):
        np.testing.assert_array_equal(x, y)

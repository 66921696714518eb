"""Reward statistics (lsf/stats.py) and UCB-Boltzmann selection (lsf/select.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chisquare

from experiments.config import FusionConfig
from lsf.learners.approximator import boltzmann_index
from lsf.select import (
    lowest_ucb_except,
    select,
    tau_lsd,
    ucb_boltzmann_probabilities,
)
from lsf.stats import RewardStats, episode_R

CFG = FusionConfig()
ALPHA_R = 0.05
TOL = 1e-12


# ---------------------------------------------------------------- reward statistics


def test_config_values_used_here() -> None:
    assert CFG.alpha_r == ALPHA_R
    assert CFG.f_ucb == 2.0
    assert CFG.sigma_th == 0.2


def test_updates_match_hand_computation() -> None:
    """R = 2, 4, 1, 3 from zero with α_R = 0.05 (eqs. 1–3), worked out by hand:

    1: R̄ = .05·2 = 0.1             R̄² = .05·4 = 0.2              σ̄² = 0.2 − 0.01 = 0.19
    2: R̄ = .2 + .95·.1 = 0.295     R̄² = .8 + .95·.2 = 0.99       σ̄² = 0.99 − 0.087025
    3: R̄ = .05 + .95·.295          R̄² = .05 + .95·.99 = 0.9905   σ̄² = 0.9905 − 0.1090650625
         = 0.33025                  (σ̄ falls: σ_max stays at step 2's σ̄)
    4: R̄ = .15 + .95·.33025        R̄² = .45 + .95·.9905          σ̄² = 1.390975
         = 0.4637375                  = 1.390975                       − 0.21505246890625
    """
    expected = [
        # R,  R̄,         R̄²,        σ̄²,                σ_max²
        (2.0, 0.1, 0.2, 0.19, 0.19),
        (4.0, 0.295, 0.99, 0.902975, 0.902975),
        (1.0, 0.33025, 0.9905, 0.8814349375, 0.902975),
        (3.0, 0.4637375, 1.390975, 1.17592253109375, 1.17592253109375),
    ]
    s = RewardStats.zero()
    for k, (R, r_mean, r2_mean, var, var_max) in enumerate(expected, start=1):
        s.update(R, ALPHA_R)
        assert s.n == k
        assert s.r_mean == pytest.approx(r_mean, abs=TOL)
        assert s.r2_mean == pytest.approx(r2_mean, abs=TOL)
        assert s.sigma == pytest.approx(math.sqrt(var), abs=TOL)
        assert s.sigma_max == pytest.approx(math.sqrt(var_max), abs=TOL)
        # eq. 3 with f_UCB = 2 and f_UCB = 1
        assert s.ucb(2.0) == pytest.approx(r_mean + 2.0 * math.sqrt(var), abs=TOL)
        assert s.ucb(1.0) == pytest.approx(r_mean + math.sqrt(var), abs=TOL)


def test_zero_stats() -> None:
    s = RewardStats.zero()
    assert (s.r_mean, s.r2_mean, s.sigma_max, s.n) == (0.0, 0.0, 0.0, 0)
    assert s.sigma == 0.0
    assert s.ucb(CFG.f_ucb) == 0.0


def test_sigma_clamped_at_zero_when_rounding_goes_negative() -> None:
    s = RewardStats(r_mean=1.0, r2_mean=1.0 - 1e-15)
    assert s.sigma == 0.0
    s = RewardStats.zero()
    for _ in range(500):  # constant R: R̄² − R̄·R̄ → 0 up to rounding
        s.update(0.3, ALPHA_R)
        assert s.sigma >= 0.0


def test_sigma_max_is_running_maximum() -> None:
    rng = np.random.default_rng(3)
    s = RewardStats.zero()
    seen: list[float] = []
    for R in np.concatenate([rng.normal(0.0, 3.0, 40), np.full(200, 1.0)]):
        s.update(float(R), ALPHA_R)
        seen.append(s.sigma)
        assert s.sigma_max == max(seen)
        assert s.sigma <= s.sigma_max
    assert s.sigma < 0.5 * s.sigma_max  # it has fallen after R settled; σ_max did not


def test_trained_enough_false_while_sigma_max_zero() -> None:
    s = RewardStats.zero()
    assert not s.trained_enough(CFG.sigma_th)
    assert not s.trained_enough(1e9)
    s = RewardStats(r_mean=1.0, r2_mean=1.0, sigma_max=0.0)  # σ̄ = 0 but σ_max = 0
    assert not s.trained_enough(CFG.sigma_th)


def test_trained_enough_boundary() -> None:
    """R̄ = 0, R̄² = 0.25 → σ̄ = 0.5 exactly; σ̄/σ_max against σ_th = 0.2."""
    th = CFG.sigma_th
    at = RewardStats(r_mean=0.0, r2_mean=0.25, sigma_max=2.5)  # ratio 0.2: not < 0.2
    assert at.sigma == 0.5
    assert not at.trained_enough(th)
    below = RewardStats(r_mean=0.0, r2_mean=0.25, sigma_max=2.5 * (1 + 1e-9))
    assert below.trained_enough(th)
    above = RewardStats(r_mean=0.0, r2_mean=0.25, sigma_max=2.5 * (1 - 1e-9))
    assert not above.trained_enough(th)
    converged = RewardStats(r_mean=3.0, r2_mean=9.0, sigma_max=1.0)  # σ̄ = 0
    assert converged.trained_enough(th)


def test_trained_enough_after_convergence() -> None:
    """A4: σ̄ first rises from the zero start, then falls once R settles; the test fires."""
    s = RewardStats.zero()
    fired = None
    for k in range(1, 400):
        s.update(5.0, ALPHA_R)
        if fired is None and s.trained_enough(CFG.sigma_th):
            fired = k
    assert fired is not None and fired > 10


def test_copy_is_independent() -> None:
    src = RewardStats.zero()
    for R in (2.0, 4.0, 1.0):
        src.update(R, ALPHA_R)
    child = src.copy()
    assert child == src and child is not src
    assert (child.r_mean, child.r2_mean, child.sigma_max) == (
        src.r_mean,
        src.r2_mean,
        src.sigma_max,
    )
    before = src.state_dict()
    child.update(100.0, ALPHA_R)
    assert child.r_mean != src.r_mean
    for k, v in before.items():
        assert src.state_dict()[k] == v
    src.update(-7.0, ALPHA_R)
    assert child.r_mean == pytest.approx(0.05 * 100.0 + 0.95 * 0.33025, abs=TOL)


def test_state_dict_round_trip(tmp_path: Path) -> None:
    s = RewardStats.zero()
    for R in (2.0, 4.0, 1.0, 3.0):
        s.update(R, ALPHA_R)
    state = s.state_dict()
    assert set(state) == {"r_mean", "r2_mean", "sigma_max", "n"}
    for v in state.values():
        assert isinstance(v, np.ndarray) and v.shape == ()
    t = RewardStats.zero()
    t.load_state_dict(state)
    assert t == s
    assert isinstance(t.r_mean, float) and isinstance(t.n, int)
    t.update(1.0, ALPHA_R)
    s.update(1.0, ALPHA_R)
    assert t == s
    # through an npz file as well (plain arrays)
    np.savez(tmp_path / "stats.npz", **s.state_dict())
    loaded = RewardStats.zero()
    with np.load(tmp_path / "stats.npz") as f:
        loaded.load_state_dict(dict(f))
    assert loaded == s


def test_update_rejects_bad_input() -> None:
    s = RewardStats.zero()
    with pytest.raises(ValueError, match="R=nan must be finite"):
        s.update(float("nan"), ALPHA_R)
    with pytest.raises(ValueError, match=r"alpha_r=0.0 must be in \(0, 1\]"):
        s.update(1.0, 0.0)
    with pytest.raises(ValueError, match=r"alpha_r=1.5 must be in \(0, 1\]"):
        s.update(1.0, 1.5)
    assert s == RewardStats.zero()


def test_episode_R() -> None:
    assert episode_R(6.0, 3.0) == 2.0
    assert episode_R(-1.5, 0.5) == -3.0
    assert episode_R(0.0, 0.0) == 0.0
    assert episode_R(5.0, 0.0) == 0.0
    assert isinstance(episode_R(3, 2), float)
    with pytest.raises(ValueError, match="episode duration T=-1.0 must be non-negative"):
        episode_R(1.0, -1.0)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=60),
    st.floats(0.01, 1.0),
)
def test_stats_invariants(rs: list[float], alpha_r: float) -> None:
    s = RewardStats.zero()
    for R in rs:
        s.update(R, alpha_r)
        assert s.sigma >= 0.0
        assert s.sigma <= s.sigma_max
        assert s.ucb(2.0) >= s.r_mean
    assert s.n == len(rs)


# ---------------------------------------------------------------- UCB-Boltzmann selection


@pytest.mark.parametrize("n", [0, 100, 1000])
def test_tau_lsd_formula(n: int) -> None:
    tau = tau_lsd(n, CFG.tau_lsd0, CFG.delta_tau_lsd)
    assert tau == pytest.approx(20.0 * math.exp(-0.004 * n), rel=TOL)


def test_tau_lsd_hand_values() -> None:
    assert tau_lsd(0, 20.0, 0.004) == 20.0
    assert tau_lsd(100, 20.0, 0.004) == pytest.approx(13.406400920712787, rel=TOL)
    assert tau_lsd(1000, 20.0, 0.004) == pytest.approx(0.36631277777468357, rel=TOL)
    with pytest.raises(ValueError, match="episode counter n_t=-1 must be non-negative"):
        tau_lsd(-1, 20.0, 0.004)


UCBS5 = np.array([1.0, 2.0, 2.5, 0.0, 3.0])
TAU5 = 1.0


def test_probabilities_formula() -> None:
    p = ucb_boltzmann_probabilities(UCBS5, TAU5)
    w = np.exp(UCBS5 / TAU5)  # eq. 4 without the max shift
    np.testing.assert_allclose(p, w / w.sum(), rtol=0, atol=TOL)
    assert p.sum() == pytest.approx(1.0, abs=TOL)
    assert 0.01 < p.min() and p.max() < 0.5  # non-trivial
    # shift invariance (the max subtraction changes nothing)
    np.testing.assert_allclose(ucb_boltzmann_probabilities(UCBS5 + 1e3, TAU5), p, atol=TOL)


def test_selection_frequencies_chisquare() -> None:
    rng = np.random.default_rng(12345)
    n_draws = 10_000
    counts = np.zeros(UCBS5.size, dtype=int)
    p = None
    for _ in range(n_draws):
        i, p = select(UCBS5, TAU5, rng)
        counts[i] += 1
    assert p is not None
    np.testing.assert_allclose(p, ucb_boltzmann_probabilities(UCBS5, TAU5), atol=0)
    result = chisquare(counts, f_exp=n_draws * p)
    assert result.pvalue > 0.001, (counts, n_draws * p)


def test_select_uses_one_uniform_of_the_generator() -> None:
    rng, twin = np.random.default_rng(7), np.random.default_rng(7)
    i, _ = select(UCBS5, TAU5, rng)
    assert i == boltzmann_index(UCBS5, TAU5, twin)
    assert rng.random() == twin.random()  # same stream position afterwards
    rng2 = np.random.default_rng(7)
    rng2.random()
    rng3 = np.random.default_rng(7)
    select(UCBS5, TAU5, rng3)
    assert rng2.random() == rng3.random()


def test_select_rejects_global_rng() -> None:
    with pytest.raises(TypeError):
        select(UCBS5, TAU5, np.random)  # type: ignore[arg-type]


@pytest.mark.parametrize("tau", [1e-6, 1e-300, 0.0])
def test_small_tau_gives_argmax(tau: float) -> None:
    p = ucb_boltzmann_probabilities(UCBS5, tau)
    assert p[4] == 1.0 and p.sum() == 1.0
    rng = np.random.default_rng(0)
    assert all(select(UCBS5, tau, rng)[0] == 4 for _ in range(200))


def test_underflowed_schedule_is_greedy() -> None:
    tau = tau_lsd(10**6, CFG.tau_lsd0, CFG.delta_tau_lsd)
    assert tau == 0.0
    assert select(UCBS5, tau, np.random.default_rng(0))[0] == 4


def test_equal_ucbs_uniform() -> None:
    for tau in (20.0, 0.5, 0.0):
        p = ucb_boltzmann_probabilities(np.full(4, 1.7), tau)
        np.testing.assert_array_equal(p, np.full(4, 0.25))
    rng = np.random.default_rng(1)
    counts = np.bincount([select([0.0] * 4, 1.0, rng)[0] for _ in range(4000)], minlength=4)
    assert chisquare(counts).pvalue > 0.001


def test_selection_rejects_bad_ucbs() -> None:
    rng = np.random.default_rng(0)
    for bad, why in (([], r"non-empty 1-D sequence, got shape \(0,\)"),
                     ([1.0, float("nan")], r"ucbs must be finite, got \[ 1\. nan\]"),
                     ([float("inf"), 0.0], r"ucbs must be finite, got \[inf  0\.\]"),
                     ([[1.0, 2.0]], r"non-empty 1-D sequence, got shape \(1, 2\)")):
        with pytest.raises(ValueError, match=why):
            ucb_boltzmann_probabilities(bad, 1.0)
        with pytest.raises(ValueError, match=why):
            select(bad, 1.0, rng)


# ---------------------------------------------------------------- module cap (footnote 1)


def test_lowest_ucb_except_picks_min() -> None:
    assert lowest_ucb_except(UCBS5, keep_index=4) == 3
    assert lowest_ucb_except(UCBS5, keep_index=0) == 3
    assert lowest_ucb_except(UCBS5, keep_index=3) == 0  # the min is B_next: next lowest


def test_lowest_ucb_except_ties_lowest_index() -> None:
    assert lowest_ucb_except([2.0, 1.0, 1.0, 1.0], keep_index=0) == 1
    assert lowest_ucb_except([2.0, 1.0, 1.0, 1.0], keep_index=1) == 2
    assert lowest_ucb_except([0.0, 0.0], keep_index=0) == 1


def test_lowest_ucb_except_errors() -> None:
    with pytest.raises(ValueError, match="no module to remove: only B_next remains"):
        lowest_ucb_except([1.0], keep_index=0)
    with pytest.raises(IndexError):
        lowest_ucb_except([1.0, 2.0], keep_index=2)
    with pytest.raises(IndexError):
        lowest_ucb_except([1.0, 2.0], keep_index=-1)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=2, max_size=25), st.data())
def test_lowest_ucb_except_property(ucbs: list[float], data: st.DataObject) -> None:
    keep = data.draw(st.integers(0, len(ucbs) - 1))
    i = lowest_ucb_except(ucbs, keep)
    assert i != keep
    others = [u for j, u in enumerate(ucbs) if j != keep]
    assert ucbs[i] == min(others)
    assert i == min(j for j, u in enumerate(ucbs) if j != keep and u == min(others))

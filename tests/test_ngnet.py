"""NGnet features and d_k (docs/algorithms.md §1), our BF-set generators and default sets.

The default sets are compared with SkyAI's files (GPL data, read at test time only, never in
the repository): the folder ``$LSF_SKYAI_NGNET`` if set, else ``../shared/reference/skyai-ngnet``
beside the checkout. Those tests skip, naming where they looked, when it is absent.
"""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial import cKDTree

from lsf.learners import bfsets
from lsf.learners.bfsets import bubble, default_bfset, grid, pack_bubbles
from lsf.learners.ngnet import NGnet
from robot.dof import dof_config

CHECKOUT = Path(__file__).resolve().parents[1]
SKYAI_DIR = Path(os.environ.get("LSF_SKYAI_NGNET")
                 or CHECKOUT.parent / "shared" / "reference" / "skyai-ngnet")
SKYAI_FILES = {
    3: "ngnet_bq3dof60.dat",
    4: "ngnet_4asym_g4.dat",
    5: "ngnet_bq01.dat",
    6: "ngnet_bq6dof01.dat",
    7: "ngnet_bq7dof04.dat",
}
#: Mean nearest-centre distances over the joint angles (docs/humanoid-model.md §6).
SKYAI_NEAREST = {3: 1.11, 4: 1.57, 5: 1.69, 6: 1.59, 7: 1.71}
DEFAULT_DOFS = tuple(SKYAI_FILES)

needs_skyai = pytest.mark.skipif(
    not SKYAI_DIR.is_dir(),
    reason=f"SkyAI reference BF files not found in {SKYAI_DIR} (LSF_SKYAI_NGNET names the folder)",
)


# ------------------------------------------------------------------------- SkyAI file parser
def _parse_tgaussian_units(text: str) -> tuple[np.ndarray, np.ndarray]:
    """(mu (K, n), invSigma (K, n, n)) from TGaussianUnit text (docs/humanoid-model.md §6)."""
    mus, invs = [], []
    block = mu = inv = None
    size = 0
    for line in text.splitlines():
        tok = line.split()
        if not tok:
            continue
        head = tok[0]
        if head == "TGaussianUnit":
            mu, inv = {}, {}
        elif head in ("Wt", "mu", "invSigma"):
            block = head
        elif head == "dim1" and block == "mu":
            size = int(tok[1])
        elif head == "val" and block == "mu":
            mu[int(tok[1])] = float(tok[2])
        elif head == "row" and block == "invSigma":
            inv[int(tok[1])] = [float(v) for v in tok[2:]]
        elif head == "end":
            if block is not None:
                block = None
            elif mu is not None:  # the unit's own end
                mus.append([mu[i] for i in range(size)])
                invs.append([inv[i] for i in range(size)])
                mu = inv = None
    return np.array(mus), np.array(invs)


@cache
def skyai_set(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(active state dims, mu on them, sigma on them) of SkyAI's set for the d-DoF config."""
    mu, inv = _parse_tgaussian_units((SKYAI_DIR / SKYAI_FILES[d]).read_text())
    diag = np.einsum("kii->ki", inv)
    active = np.nonzero(diag[0] > 1e-5)[0]
    return active, mu[:, active], 1.0 / np.sqrt(diag[:, active])


def mean_nearest(points: np.ndarray) -> float:
    return float(cKDTree(points).query(points, k=2)[0][:, 1].mean())


# ---------------------------------------------------------------------------------- features
def _random_net(rng: np.random.Generator, k: int, n: int, full: bool) -> NGnet:
    mu = rng.normal(size=(k, n))
    dims = np.arange(2, 2 + n)
    if full:
        a = rng.normal(size=(k, n, n))
        lam = a @ np.swapaxes(a, 1, 2) + 0.5 * np.eye(n)
        return NGnet(mu=mu, dims=dims, inv_sigma=lam)
    return NGnet(mu=mu, dims=dims, inv_sigma_diag=rng.uniform(0.2, 20.0, size=(k, n)))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    k=st.integers(1, 12),
    full=st.booleans(),
    x=hnp.arrays(np.float64, 6, elements=st.floats(-50, 50, allow_nan=False)),
)
def test_features_are_a_distribution(seed: int, k: int, full: bool, x: np.ndarray) -> None:
    net = _random_net(np.random.default_rng(seed), k, 3, full)
    phi = net.features(x)
    assert phi.shape == (k,)
    assert np.all(phi >= 0.0)
    assert phi.sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("full", [False, True])
def test_features_stable_far_away(full: bool) -> None:
    net = _random_net(np.random.default_rng(1), 8, 3, full)
    x = np.zeros(6)
    x[2:5] = net.mu[0] + 1e3 * np.array([3.0, -2.0, 5.0])  # ~1e3 sigma from every centre
    phi = net.features(x)
    assert np.all(np.isfinite(phi))
    assert phi.sum() == pytest.approx(1.0)
    assert phi.max() > 0.0


def test_default_set_far_state_is_finite() -> None:
    net = default_bfset(5)
    x = np.zeros(dof_config(5).state_dim)
    sigma = 1.0 / np.sqrt(net.inv_sigma_diag[0])
    x[net.dims] = net.mu[0] + 1e3 * sigma
    phi = net.features(x)
    assert np.all(np.isfinite(phi)) and phi.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("full", [False, True])
def test_batch_equals_single(full: bool) -> None:
    rng = np.random.default_rng(2)
    net = _random_net(rng, 7, 3, full)
    X = rng.normal(scale=2.0, size=(600, 6))  # noqa: N806 - more rows than one chunk
    batch = net.features_batch(X)
    single = np.array([net.features(x) for x in X])
    np.testing.assert_allclose(batch, single, rtol=1e-12, atol=1e-15)


def test_determinant_factor_matters() -> None:
    """Two 1-D units, both centred at 0, sigma 1 and 2: G = sqrt(1/sigma^2) exp(-x^2/2sigma^2)."""
    net = NGnet(mu=np.zeros((2, 1)), dims=[0], inv_sigma_diag=np.array([[1.0], [0.25]]))
    # x = 0: G = (1, 1/2), phi = (2/3, 1/3); without the det factor it would be (1/2, 1/2).
    np.testing.assert_allclose(net.features(np.array([0.0])), [2 / 3, 1 / 3], rtol=1e-12)
    # x = 1: G = (e^-0.5, 0.5 e^-0.125).
    g = np.array([np.exp(-0.5), 0.5 * np.exp(-0.125)])
    np.testing.assert_allclose(net.features(np.array([1.0])), g / g.sum(), rtol=1e-12)


def test_full_covariance_matches_gaussian_density() -> None:
    """Against the explicit N(x; mu, Sigma) formula, with a rotated covariance."""
    rng = np.random.default_rng(3)
    net = _random_net(rng, 4, 3, full=True)
    x = rng.normal(size=6)
    z = x[net.dims]
    dens = []
    for mu, lam in zip(net.mu, net.inv_sigma, strict=True):
        e = z - mu
        dens.append(np.sqrt(np.linalg.det(lam)) * np.exp(-0.5 * e @ lam @ e))
    np.testing.assert_allclose(net.features(x), np.array(dens) / np.sum(dens), rtol=1e-10)


def test_diagonal_and_full_agree() -> None:
    rng = np.random.default_rng(4)
    diag = _random_net(rng, 5, 3, full=False)
    full = NGnet(mu=diag.mu, dims=diag.dims, inv_sigma=_diag(diag))
    X = rng.normal(size=(20, 6))  # noqa: N806
    np.testing.assert_allclose(diag.features_batch(X), full.features_batch(X), rtol=1e-12)


def _diag(net: NGnet) -> np.ndarray:
    k, n = net.mu.shape
    out = np.zeros((k, n, n))
    out[:, np.arange(n), np.arange(n)] = net.inv_sigma_diag
    return out


def test_features_read_only_dims() -> None:
    net = _random_net(np.random.default_rng(5), 4, 3, full=False)
    x = np.random.default_rng(6).normal(size=6)
    y = x.copy()
    y[[0, 1, 5]] += 100.0  # not BF dims
    np.testing.assert_array_equal(net.features(x), net.features(y))


def test_exactly_one_covariance_form() -> None:
    with pytest.raises(ValueError):
        NGnet(mu=np.zeros((2, 1)), dims=[0])
    with pytest.raises(ValueError):
        NGnet(
            mu=np.zeros((2, 1)),
            dims=[0],
            inv_sigma_diag=np.ones((2, 1)),
            inv_sigma=np.ones((2, 1, 1)),
        )


@pytest.mark.parametrize("full", [False, True])
def test_state_dict_round_trip(full: bool) -> None:
    net = _random_net(np.random.default_rng(7), 5, 3, full)
    state = net.state_dict()
    assert all(type(v) is np.ndarray for v in state.values())
    back = NGnet.from_state_dict(state)
    for key, value in state.items():
        np.testing.assert_array_equal(back.state_dict()[key], value)


# ------------------------------------------------------------------------------------- d_k
def test_neighbour_distances_by_hand() -> None:
    """dims (3, 5, 6); C_p = state dims 5, 6. Centres on C_p: (0,0), (1,0), (0,3), (4,3)."""
    mu = np.array([[9.0, 0, 0], [-9.0, 1, 0], [0.0, 0, 3], [0.0, 4, 3]])
    sigma = np.array(
        [
            [0.1, 0.5, 0.5],  # spread 0.5 < nearest 1 -> 1
            [0.1, 2.0, 0.2],  # spread 2 > nearest 1 -> 2
            [0.1, 1000.0, 0.2],  # sigma 1000 ignored -> max(3, 0.2) = 3
            [3.0, 1000.0, 600.0],  # all C_p sigmas > 500 -> 500 (qy's 3 is not in C_p)
        ]
    )
    net = NGnet(mu=mu, dims=[3, 5, 6], inv_sigma_diag=1.0 / sigma**2)
    np.testing.assert_allclose(net.neighbour_distances(slice(5, 7)), [1.0, 2.0, 3.0, 500.0])
    np.testing.assert_allclose(net.neighbour_distances([5, 6]), [1.0, 2.0, 3.0, 500.0])


def test_neighbour_distances_full_covariance() -> None:
    """Rotated 2-D covariance with eigenvalues 4 and 0.25: the spread term is sqrt(4) = 2."""
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s], [s, c]])
    cov = rot @ np.diag([4.0, 0.25]) @ rot.T
    lam = np.linalg.inv(cov)
    net = NGnet(mu=np.array([[0.0, 0.0], [1.5, 0.0]]), dims=[5, 6], inv_sigma=np.stack([lam] * 2))
    np.testing.assert_allclose(net.neighbour_distances(slice(5, 7)), [2.0, 2.0])
    # On C_p = dim 5 alone the spread is sqrt(cov[0, 0]) = 1.92, above the nearest 1.5.
    np.testing.assert_allclose(net.neighbour_distances([5]), [np.sqrt(cov[0, 0])] * 2)
    # Scaled by 1e5: sqrt-eigenvalues 632 (ignored) and 158 (kept).
    wide = NGnet(mu=net.mu, dims=[5, 6], inv_sigma=np.stack([lam / 1e5] * 2))
    np.testing.assert_allclose(wide.neighbour_distances([5, 6]), [np.sqrt(0.25e5)] * 2)


def test_neighbour_distances_need_bf_dims() -> None:
    net = NGnet(mu=np.zeros((2, 1)), dims=[5], inv_sigma_diag=np.ones((2, 1)))
    with pytest.raises(ValueError):
        net.neighbour_distances(slice(5, 7))


# -------------------------------------------------------------------------------------- grid
def test_grid_follows_gen_grid() -> None:
    bounds = [(-1.0, 2.0), (0.5, 0.5), (0.0, 4.0), (-2.0, 2.0)]
    net = grid([3, 2, 1, 2], bounds, dims=[5, 6, 7, 8])
    assert net.K == 12 and net.n == 4
    np.testing.assert_array_equal(net.dims, [5, 6, 7, 8])
    # First dimension fastest, then the second, ...: unit index = i0 + 3 (i1 + 2 (i3)).
    expected = np.array(
        [[a, b, 2.0, c] for c in (-2.0, 2.0) for b in (0.5, 0.5) for a in (-1.0, 0.5, 2.0)]
    )
    np.testing.assert_allclose(net.mu, expected)
    # Auto sigma 0.375 range / (N - 1); min = max and N = 1 are don't-care (1e-6).
    inv = net.inv_sigma_diag[0]
    np.testing.assert_allclose(inv[[0, 3]], 1.0 / np.array([0.375 * 3 / 2, 0.375 * 4]) ** 2)
    np.testing.assert_allclose(inv[[1, 2]], 1e-6)
    assert np.all(net.inv_sigma_diag == inv)


def test_grid_explicit_sigma_and_skyai_4dof_widths() -> None:
    net = grid([2, 2], [(0.0, 1.0), (0.0, 1.0)], sigma=[0.5, 0.25])
    np.testing.assert_allclose(net.inv_sigma_diag, [[4.0, 16.0]] * 4)
    g4 = grid([4] * 4, [(-1.57, 3.14)] * 2 + [(-3.14, 3.14)] * 2)
    np.testing.assert_allclose(1.0 / np.sqrt(g4.inv_sigma_diag[0]), [0.58875] * 2 + [0.785] * 2)


# ----------------------------------------------------------------------------------- bubbles
BOX = [(-1.0, 2.0), (0.0, 1.5)]


def test_bubble_is_deterministic_for_a_seed() -> None:
    a, b = bubble(25, BOX, seed=11), bubble(25, BOX, seed=11)
    np.testing.assert_array_equal(a.mu, b.mu)
    np.testing.assert_array_equal(a.inv_sigma_diag, b.inv_sigma_diag)
    assert not np.allclose(bubble(25, BOX, seed=12).mu, a.mu)


def test_bubble_packing_is_uniform_and_inside() -> None:
    box = [(-1.57, 3.14), (-1.57, 1.57)]  # the q1, q8 ranges
    packing = pack_bubbles(30, box, seed=3)
    assert packing.converged
    c, r = packing.centres, packing.radius
    lo, hi = np.array(box).T
    assert np.all(c >= lo) and np.all(c <= hi)
    nearest = cKDTree(c).query(c, k=2)[0][:, 1]
    # Settled bubbles touch (overlap <= ~0.1, where the radius force balances): nearest
    # distances ~ 2R and nearly equal; random points are far from that.
    assert 2 * r - 0.12 < nearest.mean() <= 2 * r
    assert nearest.std() / nearest.mean() < 0.1
    rand = np.random.default_rng(3).uniform(lo, hi, size=(30, 2))
    rand_nearest = cKDTree(rand).query(rand, k=2)[0][:, 1]
    assert rand_nearest.std() / rand_nearest.mean() > 0.25
    net = bubble(30, box, seed=3, sratio=0.6)
    np.testing.assert_allclose(1.0 / np.sqrt(net.inv_sigma_diag), 0.6 * r)


def test_bubble_centres_clipped_into_a_small_box() -> None:
    """With m R < 0.1 the soft walls alone let pressed bubbles out; the result is clipped."""
    packing = pack_bubbles(40, BOX, seed=3)
    lo, hi = np.array(BOX).T
    assert np.all(packing.centres >= lo) and np.all(packing.centres <= hi)


def test_bubble_flat_dimension_is_dont_care() -> None:
    net = bubble(10, [(0.0, 1.0), (0.3, 0.3)], seed=0)
    np.testing.assert_allclose(net.mu[:, 1], 0.3)
    np.testing.assert_allclose(net.inv_sigma_diag[:, 1], 1e-6)


def test_bubble_max_steps_cap_warns() -> None:
    with pytest.warns(RuntimeWarning, match="max_steps"):
        bubble(10, BOX, seed=0, max_steps=5)


# ------------------------------------------------------------------------------ default sets
def _joint_positions(net: NGnet) -> np.ndarray:
    return np.nonzero(net.dims >= 5)[0]


@pytest.mark.parametrize("d", DEFAULT_DOFS)
def test_default_set_reads_the_active_dims(d: int) -> None:
    net = default_bfset(d)
    cp = dof_config(d).cp
    joints = list(range(cp.start, cp.stop))
    expected = [3, *joints] if d in (6, 7) else joints
    np.testing.assert_array_equal(net.dims, expected)
    assert net.is_diagonal
    dk = net.neighbour_distances(cp)
    assert dk.shape == (net.K,) and np.all(dk > 0)


@needs_skyai
@pytest.mark.parametrize("d", DEFAULT_DOFS)
def test_default_set_matches_skyai(d: int) -> None:
    net = default_bfset(d)
    active, smu, ssigma = skyai_set(d)
    np.testing.assert_array_equal(net.dims, active)  # SkyAI's left joints sit at 5.. too
    assert net.K == len(smu)
    sigma = 1.0 / np.sqrt(net.inv_sigma_diag)
    np.testing.assert_allclose(sigma.mean(axis=0), ssigma.mean(axis=0), rtol=0.10)
    # Same covered ranges, per active dimension.
    np.testing.assert_allclose(net.mu.min(axis=0), smu.min(axis=0), atol=0.25)
    np.testing.assert_allclose(net.mu.max(axis=0), smu.max(axis=0), atol=0.25)
    # Nearest-centre distances on the joint angles (u-space).
    jp = _joint_positions(net)
    ours = mean_nearest(net.mu[:, jp])
    assert ours == pytest.approx(SKYAI_NEAREST[d], rel=0.15)
    assert ours == pytest.approx(mean_nearest(smu[:, active >= 5]), rel=0.15)


@needs_skyai
def test_skyai_parser_reads_a_grid_file() -> None:
    active, mu, sigma = skyai_set(4)
    np.testing.assert_array_equal(active, [5, 6, 7, 8])
    assert mu.shape == (256, 4)
    np.testing.assert_allclose(sigma[0], [0.58875, 0.58875, 0.785, 0.785], rtol=1e-4)


def test_default_set_16dof_is_none() -> None:
    assert default_bfset(16) is None
    assert bfsets.build_default_bfset(16) is None


def test_default_sets_load_identically() -> None:
    first = {d: default_bfset(d).state_dict() for d in DEFAULT_DOFS}
    assert default_bfset(5) is default_bfset(5)  # cached
    default_bfset.cache_clear()
    for d in DEFAULT_DOFS:
        again = default_bfset(d).state_dict()
        assert again.keys() == first[d].keys()
        for key in again:
            np.testing.assert_array_equal(again[key], first[d][key])


def test_stored_grid_set_equals_regenerated() -> None:
    stored, fresh = default_bfset(4).state_dict(), bfsets.build_default_bfset(4).state_dict()
    for key in stored:
        np.testing.assert_array_equal(stored[key], fresh[key])


@pytest.mark.slow
def test_stored_sets_equal_regenerated(tmp_path: Path) -> None:
    """Re-running the generator reproduces the committed files (about 10-20 s)."""
    for d, path in bfsets.generate_default_bfsets(tmp_path).items():
        with np.load(path) as fresh, np.load(bfsets.default_bfset_path(d)) as stored:
            assert fresh.files == stored.files
            for key in fresh.files:
                np.testing.assert_allclose(fresh[key], stored[key], rtol=1e-9, atol=1e-12)

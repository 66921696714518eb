"""Shared test set-up: one BLAS thread, as the `lsf` command sets (determinism and speed), and
simulator fixtures on the real ODE engine (no mocks).

Caution for test authors: do not keep a simulator inside a reference cycle, e.g. with
``pytest.raises(SimulationDiverged) as excinfo`` (the traceback holds the test frame, which
holds ``excinfo``). Until robot/sim.py guards against it, the cyclic garbage collector may then
free PyODE's World before its Bodies and segfault the whole test run; see
``test_simulator_in_a_garbage_cycle_does_not_crash`` in test_robot.py.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import importlib  # noqa: E402  (after the BLAS set-up)
from collections.abc import Callable  # noqa: E402

import pytest  # noqa: E402

from robot.model import Pose  # noqa: E402
from robot.sim import SimConfig, Simulator  # noqa: E402

MakeSim = Callable[..., Simulator]

RAY_MISSING = "Ray is not installed (pip install -r requirements-ray.txt; make setup does)"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked ``ray`` skip, with the reason, when ``import ray`` fails."""
    ray_items = [item for item in items if item.get_closest_marker("ray")]
    if not ray_items:
        return
    try:
        importlib.import_module("ray")
    except ImportError:
        for item in ray_items:
            item.add_marker(pytest.mark.skip(reason=RAY_MISSING))


def _make(config: SimConfig | None = None, pose: str | Pose | None = None) -> Simulator:
    sim = Simulator(config)
    if pose is not None:
        sim.reset(pose)
    return sim


@pytest.fixture
def make_sim() -> MakeSim:
    """``make_sim(config=None, pose=None)``: a fresh simulator, reset to ``pose`` if given."""
    return _make


@pytest.fixture(scope="module")
def make_module_sim() -> MakeSim:
    """As :func:`make_sim`, for module-scoped fixtures that share one simulation."""
    return _make

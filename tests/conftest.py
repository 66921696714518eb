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

from collections.abc import Callable  # noqa: E402  (after the BLAS set-up)

import pytest  # noqa: E402

from robot.model import Pose  # noqa: E402
from robot.sim import SimConfig, Simulator  # noqa: E402

MakeSim = Callable[..., Simulator]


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

"""Shared test set-up: one BLAS thread and the pinned arithmetic, as the `lsf` command sets
(determinism and speed), and simulator fixtures on the real ODE engine (no mocks).

Caution for test authors: do not keep a simulator inside a reference cycle, e.g. with
``pytest.raises(SimulationDiverged) as excinfo`` (the traceback holds the test frame, which
holds ``excinfo``). Until robot/sim.py guards against it, the cyclic garbage collector may then
free PyODE's World before its Bodies and segfault the whole test run; see
``test_simulator_in_a_garbage_cycle_does_not_crash`` in test_robot.py.
"""

from __future__ import annotations

from lsf.arithmetic import set_up

set_up()  # before numpy loads: one BLAS thread, the pinned arithmetic (lsf/arithmetic.py)

import importlib  # noqa: E402  (after the arithmetic set-up)
import os  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import pytest  # noqa: E402

from robot.model import Pose  # noqa: E402
from robot.sim import SimConfig, Simulator  # noqa: E402

MakeSim = Callable[..., Simulator]

RAY_MISSING = "Ray is not installed (pip install -r requirements-ray.txt; make setup does)"


#: Fixtures that make whole runs (the physics included) for the tests that read them: a test that
#: uses one is an ``integration`` test.
RUN_FIXTURES = frozenset({"smoke_maze", "smoke_mixed", "smoke", "reference", "ref",
                          "pool_runs", "portable_runs"})
#: Fixtures whose runs are separate processes started as the session starts (by their module's
#: ``start_background_runs``), so that they run on the second core beside the other tests; the
#: tests that use them run last. Under pytest-xdist the fixture starts them when first used.
BACKGROUND_FIXTURES = frozenset({"portable_runs"})
_background: list[Any] = []  # the modules whose background runs were started


def _in_background(item: pytest.Item) -> bool:
    return bool(BACKGROUND_FIXTURES.intersection(getattr(item, "fixturenames", ())))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests that read a whole run are marked ``integration``, and those whose runs go in the
    background run last; tests marked ``ray`` skip, with the reason, when ``import ray``
    fails."""
    for item in items:
        if RUN_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.integration)
    items.sort(key=_in_background)  # stable: the others keep their order
    ray_items = [item for item in items if item.get_closest_marker("ray")]
    if not ray_items:
        return
    try:
        importlib.import_module("ray")
    except ImportError:
        for item in ray_items:
            item.add_marker(pytest.mark.skip(reason=RAY_MISSING))


def pytest_collection_finish(session: pytest.Session) -> None:
    """Start the background runs of the selected tests (BACKGROUND_FIXTURES). Under
    pytest-xdist (`make test`) every worker collects every test, and the cores are the
    workers': the fixture starts the runs, in the worker that needs them."""
    if session.config.option.collectonly:
        return
    for item in session.items:
        module = getattr(item, "module", None)
        if _in_background(item) and module not in _background:
            _background.append(module)  # stopped and removed as the session finishes
            if "PYTEST_XDIST_WORKER" not in os.environ:
                module.start_background_runs()  # type: ignore[union-attr]


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Stop background runs still going (a session cut short) and remove their files."""
    for module in _background:
        module.stop_background_runs()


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


@dataclass(frozen=True)
class SmokeRun:
    """A finished run: its config, its run file (checkpoints beside it), the agent that ran it."""

    config: Any  # experiments.config.RunConfig
    path: Path
    agent: Any  # lsf.engine.Fusion


def _smoke_run(tmp_path_factory: pytest.TempPathFactory, name: str, **overrides: Any
               ) -> SmokeRun:
    """The smoke HumanoidMaze run of seed 0 with ``overrides``, in this process, a checkpoint
    every 4 episodes."""
    import experiments.run.runner as runner
    from experiments.config import preset

    config = preset("smoke", task="maze", seed=0, **overrides)
    out = tmp_path_factory.mktemp(name) / "maze-s0.h5"
    agents: list[Any] = []
    make_agent = runner.make_agent

    def keep(config: Any) -> Any:
        agents.append(make_agent(config))
        return agents[-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runner, "make_agent", keep)
        path = runner.run(config, out, checkpoint_every=4, command="pytest")
    (agent,) = agents
    return SmokeRun(config, Path(path), agent)


@pytest.fixture(scope="session")
def smoke_maze(tmp_path_factory: pytest.TempPathFactory) -> SmokeRun:
    """The smoke HumanoidMaze run of seed 0 (36 episodes, in this process, a checkpoint every 4
    episodes), made once for every test that reads it. Read it, never change it: copy the files
    (and do not drive the agent) to work on them."""
    return _smoke_run(tmp_path_factory, "smoke-maze")


@pytest.fixture(scope="session")
def smoke_mixed(tmp_path_factory: pytest.TempPathFactory) -> SmokeRun:
    """As :func:`smoke_maze`, with the mixed primitive schedule (docs/maze.md §11; the smoke
    preset's 0.15 s segments): `lsf run maze --preset smoke --seed 0 --primitive-schedule
    mixed --checkpoint-every 4`."""
    from tasks.schedule import ScheduleConfig

    return _smoke_run(tmp_path_factory, "smoke-mixed", schedule=ScheduleConfig(
        "mixed", chain_segment=0.15))

"""The simulator benchmark: its pure-C anchor simulates exactly our model (bit-identical states)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from experiments.bench import scenarios as bench_scenarios
from experiments.bench import sim as bs
from experiments.bench.c_driver import Inputs
from experiments.run.runfile.arithmetic import fingerprint
from lsf_cli.main import cli
from robot.model import HUMANOID

N_CONTROL = 40  # 0.2 s
WARMUP = 10


@pytest.fixture(scope="module")
def binary(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh compile (in a temp dir, so that it never races bench/build/)."""
    return bs.compile_c(tmp_path_factory.mktemp("build") / "sim_c", force=True)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, np.ndarray], Inputs]:
    targets = {s: bs.scenario_targets(s, N_CONTROL, seed=3) for s in bs.SCENARIOS}
    return targets, bs.write_inputs(tmp_path_factory.mktemp("inputs"), targets)


@pytest.mark.parametrize("step_function", bs.STEP_FUNCTIONS)
@pytest.mark.parametrize("scenario", bs.SCENARIOS)
def test_c_driver_state_is_bit_identical_to_python(
    binary: Path, inputs: tuple[dict[str, np.ndarray], Inputs], scenario: str,
    step_function: str,
) -> None:
    targets, files = inputs
    py = bs.run_python(targets[scenario], step_function, WARMUP)
    c = bs.run_c(bs.c_command(binary, files, scenario, step_function, WARMUP))
    assert py.steps == c.steps == (N_CONTROL - WARMUP) * HUMANOID.steps_per_control
    assert py.contacts == c.contacts > 0
    assert py.state == c.state  # exact: positions, quaternions and velocities of all 18 bodies
    assert c.us_per_step > 0 and py.us_per_step > 0


def test_quickstep_is_reproducible_within_one_process() -> None:
    """QuickStep draws from ODE's global RNG; the runner reseeds it, so runs repeat exactly."""
    t = bs.scenario_targets("flailing", 20, seed=1)
    assert bs.run_python(t, "quick", 5).state == bs.run_python(t, "quick", 5).state


def test_scenarios_are_pure_functions_of_the_seed_within_the_limits() -> None:
    lo, hi = bench_scenarios.flail_range(HUMANOID)
    lying = np.array(HUMANOID.pose("lying").q)
    for name in bs.SCENARIOS:
        a = bs.scenario_targets(name, 300, seed=7)
        assert a.shape == (300, HUMANOID.n_joints) and a.dtype == np.float64
        assert np.array_equal(a, bs.scenario_targets(name, 300, seed=7))
        np.testing.assert_allclose(a[0], lying, atol=1e-12)  # every scenario starts lying
    flail = bs.scenario_targets("flailing", 300, seed=7)
    assert not np.array_equal(flail, bs.scenario_targets("flailing", 300, seed=8))
    assert np.all(flail >= np.minimum(lo, lying) - 1e-12)
    assert np.all(flail <= np.maximum(hi, lying) + 1e-12)
    for posture in bench_scenarios.crawl_postures():
        for j, q in zip(HUMANOID.joints, posture, strict=True):
            assert j.lo is None or j.lo <= q <= j.hi


def test_run_benchmark_json_shape() -> None:
    res = bs.run_benchmark(seconds=0.1, repeats=1, warmup_seconds=0.02, command="test")
    res = json.loads(json.dumps(res))
    assert set(res["scenarios"]) == set(bs.SCENARIOS)
    for rec in res["scenarios"].values():
        for fn in bs.STEP_FUNCTIONS:
            r = rec[fn]
            assert {"python_us", "c_us", "ratio", "contacts", "identical", "python_loop_us",
                    "python_loop_ratio"} <= set(r)
            assert r["python_us"] > 0 and r["c_us"] > 0 and r["ratio"] > 0
            assert r["identical"] is True
        assert rec["step_over_quick"]["c"] > 0
    meta = res["meta"]
    for key in ("command", "date", "git_commit", "ode_version", "seconds", "repeats", "nproc"):
        assert key in meta
    assert meta["command"] == "test" and meta["seconds"] == 0.1 and meta["repeats"] == 1
    assert meta["arithmetic"] == fingerprint()  # the kernels the timings ran on


def test_cli_rejects_bad_arguments_in_one_line() -> None:
    out = CliRunner().invoke(cli, ["bench", "sim", "--seconds", "0"])
    assert out.exit_code == 2
    assert out.output.strip().count("\n") == 0 and "--seconds" in out.output


def test_cli_start_up_imports_no_plotting_signal_or_ray() -> None:
    """`lsf --help`, `lsf robot info` and `lsf show` start in well under a second: the CLI's
    import pulls in none of matplotlib, scipy.signal or ray (each command imports its own)."""
    import subprocess
    import sys

    heavy = ("matplotlib", "scipy.signal", "ray")
    code = ("import sys, lsf_cli.main; "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert proc.stdout.strip() == ""
    from experiments.analysis.plots import FIGURES
    from lsf_cli.results import FIGURES as CLI_FIGURES

    assert CLI_FIGURES == FIGURES


def test_episode_profile_splits_the_time_and_both_loops_agree(tmp_path: Path) -> None:
    from experiments.bench import episode as be

    recs = {}
    be.run_one("crawl-scratch-3dof", "step", "c", True, 0, 1.0, tmp_path, max_time=0.05)
    for loop in be.LOOPS:
        rec, res = be.run_one("crawl-scratch-3dof", "step", loop, True, 0, 1.0, tmp_path,
                              max_time=0.3)
        recs[loop] = (rec, res)
        assert rec["loop"] == loop and set(rec["shares"]) == set(be.SHARES)
        assert all(v >= 0 for v in rec["seconds"].values())
        assert sum(rec["shares"].values()) == pytest.approx(1.0)
        assert rec["shares"]["world_step"] > 0.3 and rec["physics_steps"] > 1000
        assert 0 < rec["outside_world_step"] < 1
    assert recs["python"][1] == recs["c"][1]  # the same episode, bit for bit


def test_bench_episode_rejects_bad_arguments_in_one_line() -> None:
    out = CliRunner().invoke(cli, ["bench", "episode", "--maze-seconds", "0"])
    assert out.exit_code == 2
    assert out.output.strip().count("\n") == 0 and "--maze-seconds" in out.output


def test_run_cost_says_what_it_measured_and_what_it_extrapolated() -> None:
    from experiments.bench.cost import cost_lines, run_cost

    run = Path(__file__).resolve().parents[1] / "bench/results/runs/crawl-scratch-3dof-step-s0.h5"
    cost = run_cost([run])
    (m,) = cost["measured"]
    assert (m["task"], m["step_function"], m["agent"]) == ("crawl", "step", "scratch")
    assert m["episodes"] == 300 and 0 < m["outside_world_step"] < 1
    c = cost["step"]
    assert [s["measured"] for s in c["stages"]] == [True, False, False, False]
    assert c["ten_runs_cpu_hours"] == pytest.approx(10 * c["one_run_cpu_hours"])
    assert sum(s["cpu_hours"] for s in c["stages"]) == pytest.approx(c["one_run_cpu_hours"])
    text = "\n".join(cost_lines(cost))
    assert "NOT measured" in text and "quick" not in cost
    t = c["typical"]
    assert sum(s["typical_cpu_hours"] for s in c["stages"]) == pytest.approx(t["one_run_cpu_hours"])
    assert t["ten_runs_cpu_hours"] == pytest.approx(10 * t["one_run_cpu_hours"])


def test_an_episode_that_waited_for_a_core_moves_the_bound_not_the_typical_cost(
        tmp_path: Path) -> None:
    """Wall time counts waiting for a core (another job; a session's start): the upper bound
    grows with it, the cost at the median episode's rate does not."""
    import h5py

    from experiments.bench.cost import run_cost

    src = Path(__file__).resolve().parents[1] / "bench/results/runs/crawl-scratch-3dof-step-s0.h5"
    run = tmp_path / "run.h5"
    shutil.copyfile(src, run)
    before = run_cost([run])["step"]
    with h5py.File(run, "r+") as f:
        rows = f["episodes"][()]
        rows["wall_s"][-1] *= 100  # one long episode waited 99 times its work
        f["episodes"][...] = rows
    after = run_cost([run])["step"]
    assert after["one_run_cpu_hours"] > 1.1 * before["one_run_cpu_hours"]
    assert after["typical"]["one_run_cpu_hours"] == pytest.approx(
        before["typical"]["one_run_cpu_hours"], rel=0.01)


def test_checkpoint_cost_rewrites_a_checkpoint(tmp_path: Path) -> None:
    from experiments.bench.cost import checkpoint_cost
    from experiments.run import checkpoint

    rng = np.random.default_rng(0)
    arrays = {f"modules/{i}/policy/theta": rng.normal(size=(50, 40)) for i in range(3)}
    run = tmp_path / "run.h5"
    checkpoint.save(run, 7, arrays, {"note": "test"}, {})
    res = checkpoint_cost(checkpoint.checkpoint_path(run), repeats=1)
    assert res["modules"] == 3 and res["array_bytes"] == 3 * 50 * 40 * 8
    assert res["checkpoint_save"]["bytes"] > res["array_bytes"]
    assert set(res["variants"]) == {"none", "lzf", "lzf+shuffle", "gzip1", "gzip1+shuffle"}
    assert all(v["bytes"] > 0 and v["write_s"] > 0 for v in res["variants"].values())

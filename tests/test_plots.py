"""Figures 4–7, `lsf plot` and `lsf show` on small synthetic, schema-true run files."""

from __future__ import annotations

import fcntl
import math
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.collections import PolyCollection

from experiments.analysis import plots, runsets
from experiments.run.runfile import Recorder, RecordError, read_poses
from lsf_cli.main import cli
from robot.model import HUMANOID, Link

TASKS = ("crawl", "turn-left", "turn-right")
PER_TASK = 20  # episodes per task: changes at 20 and 40
CONFIGURED = 3 * PER_TASK
LENGTHS = (60, 45, 60)  # run 1 is unfinished
DT = 0.1
POSE_SECONDS = 5.0
WALLS = [((-0.5, -0.5), (1.5, -0.5)), ((-0.5, 0.5), (1.5, 0.5)), ((1.5, -0.5), (1.5, 0.5))]

# module id -> (task, LS, source)
MODULES = {
    0: ("crawl", "scratch", -1), 1: ("crawl", "scratch", -1), 2: ("crawl", "accel", 0),
    3: ("turn-left", "scratch", -1), 4: ("turn-left", "free", 3),
    5: ("turn-right", "scratch", -1), 6: ("turn-right", "accel", 5),
}


def _schedule(task: str, rng: np.random.Generator, n: int) -> np.ndarray:
    ids = [m for m, (t, _, _) in MODULES.items() if t == task]
    return rng.choice(ids, size=n)


def _poses(n: int) -> np.ndarray:
    """The standing model translated along +x and turning about z: (n, 18, 7)."""
    t = np.arange(n) * DT
    base = np.array([link.pos for link in HUMANOID.links])
    frames = np.zeros((n, len(HUMANOID.links), 7))
    for k, tk in enumerate(t):
        yaw = 0.2 * tk
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        frames[k, :, :3] = base @ rot.T + [0.2 * tk, 0.0, HUMANOID.base_height]
        frames[k, :, 3:] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    return frames


def make_run(path: Path, seed: int, n: int, poses: bool = False,
             extra: dict | None = None) -> Path:
    config = {"episodes": CONFIGURED, "seed": seed, "physics": {"step_function": "quick"},
              "preset": "smoke", "task": "maze", "ls": "fusion", **(extra or {})}
    rng = np.random.default_rng(seed)
    with Recorder.create(path, config, command=f"lsf run maze-sequence --seed {seed}") as rec:
        for mid, (task, ls, source) in MODULES.items():
            rec.append("modules", {"id": mid, "task": task, "ls": ls, "source": source,
                                   "u_space": "3dof", "x_space": "3dof",
                                   "created": 20 * TASKS.index(task), "removed": -1})
        rec.set_module_removed(1, 15)
        for j, task in enumerate(TASKS):
            eps = range(j * PER_TASK, min(n, (j + 1) * PER_TASK))
            for ep, mid in zip(eps, _schedule(task, rng, PER_TASK), strict=False):
                ret = float(rng.normal(j, 1.0))
                rec.append("episodes", {
                    "episode": ep, "task": task, "task_episode": ep - j * PER_TASK,
                    "module": int(mid), "ls": MODULES[int(mid)][1], "dof": "3dof",
                    "return": ret, "R": ret / 20.0, "duration": 20.0,
                })
            rec.flush()
        if poses:
            rec.add_poses(n - 1, _poses(round(POSE_SECONDS / DT)), DT, WALLS)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    d = tmp_path_factory.mktemp("runs")
    return [make_run(d / f"run{i}.h5", i, n, poses=i == 2) for i, n in enumerate(LENGTHS)]


@pytest.fixture(scope="module")
def loaded(runs: list[Path]) -> list[plots.Run]:
    return [plots.load_run(p) for p in runs]


def _by_gid(fig, prefix: str) -> list:
    return [a for ax in fig.axes for a in ax.get_children()
            if (a.get_gid() or "").startswith(prefix)]


# ----------------------------------------------------------------------------- record.py
def test_poses_round_trip(runs: list[Path]) -> None:
    rec = read_poses(runs[2])
    assert rec is not None and rec.episode == LENGTHS[2] - 1 and rec.dt == DT
    assert rec.frames.shape == (round(POSE_SECONDS / DT), 18, 7)
    np.testing.assert_array_equal(rec.frames, _poses(len(rec.frames)))
    assert rec.walls == WALLS
    assert read_poses(runs[0]) is None
    with pytest.raises(RecordError, match="no poses recorded for episode 3"):
        read_poses(runs[2], episode=3)


def test_add_poses_rejects_a_bad_shape(tmp_path: Path) -> None:
    with Recorder.create(tmp_path / "r.h5", {}) as rec, pytest.raises(ValueError, match="7"):
        rec.add_poses(0, np.zeros((4, 18, 3)), DT, [])


# ----------------------------------------------------------------------------- figures
def test_fig4_one_line_per_run_and_a_circle_per_scratch_episode(loaded: list[plots.Run]) -> None:
    fig = plots.make_fig4(loaded)
    lines = _by_gid(fig, "return:")
    assert [ln.get_label() for ln in lines] == ["seed 0", "seed 1", "seed 2"]  # by seed
    for i, run in enumerate(loaded):
        (line,) = _by_gid(fig, f"return:seed {i}")
        np.testing.assert_array_equal(line.get_ydata(), run.episodes["return"])
        (circles,) = _by_gid(fig, f"scratch:seed {i}")
        n_scratch = int(np.count_nonzero(run.episodes["ls"] == b"scratch"))
        assert 0 < n_scratch < len(run.episodes)
        assert len(circles.get_xdata()) == n_scratch
        assert circles.get_marker() == "o" and circles.get_markerfacecolor() == "none"
        assert circles.get_linestyle() == "None"


def test_fig4_takes_the_first_five_runs(loaded: list[plots.Run]) -> None:
    fig = plots.make_fig4(loaded * 3)
    assert len(_by_gid(fig, "return:")) == plots.MAX_RUNS_FIG4


def test_fig5_return_dotted_and_module_index_on_a_second_axis(loaded: list[plots.Run]) -> None:
    run = loaded[0]
    fig = plots.make_fig5(run)
    (ret,) = _by_gid(fig, "return")
    (module,) = _by_gid(fig, "module")
    (circles,) = _by_gid(fig, "scratch")
    assert ret.get_linestyle() == ":" and module.get_linestyle() == "-"
    assert module.get_drawstyle() == "steps-post"
    assert ret.axes is not module.axes and module.axes.get_shared_x_axes().joined(
        module.axes, ret.axes)
    np.testing.assert_array_equal(module.get_ydata(), run.episodes["module"])
    np.testing.assert_array_equal(module.get_xdata(), run.episodes["episode"])
    assert len(circles.get_xdata()) == np.count_nonzero(run.episodes["ls"] == b"scratch")


def test_fig6_mean_over_the_runs_that_have_the_episode(loaded: list[plots.Run]) -> None:
    fig = plots.make_fig6(loaded)
    (mean,) = _by_gid(fig, "mean")
    x, y = mean.get_xdata(), mean.get_ydata()
    np.testing.assert_array_equal(x, np.arange(max(LENGTHS)))
    ret = [r.episodes["return"] for r in loaded]
    short = LENGTHS[1]
    np.testing.assert_allclose(y[:short], np.mean([r[:short] for r in ret], axis=0))
    np.testing.assert_allclose(y[short:], np.mean([ret[0][short:], ret[2][short:]], axis=0))


def test_fig6_task_changes_from_the_data(loaded: list[plots.Run]) -> None:
    fig = plots.make_fig6(loaded)
    changes = [ln.get_xdata()[0] for ln in _by_gid(fig, "task-change")]
    assert changes == [PER_TASK, 2 * PER_TASK]
    labels = {t.get_gid(): t.get_position()[0] for t in _by_gid(fig, "task:")}
    assert labels == {"task:crawl": 0, "task:turn-left": PER_TASK,
                      "task:turn-right": 2 * PER_TASK}


def test_task_segments_of_the_papers_sequence() -> None:
    tasks = ["crawl"] * 1500 + ["turn-left"] * 1000 + ["turn-right"] * 1000 + ["maze"] * 500
    episodes = np.zeros(len(tasks), dtype=[("episode", "i8"), ("task", "S16")])
    episodes["episode"] = np.arange(len(tasks))
    episodes["task"] = tasks
    run = plots.Run(Path("x.h5"), episodes, np.zeros(0), {})
    assert plots.task_segments([run]) == [(0, "crawl"), (1500, "turn-left"),
                                          (2500, "turn-right"), (3500, "maze")]


def test_fig7_one_snapshot_per_second_fading(loaded: list[plots.Run]) -> None:
    poses = plots.load_poses(loaded[2])
    fig = plots.make_fig7(poses)
    snaps = _by_gid(fig, "snapshot:")
    assert len(snaps) == int(POSE_SECONDS)  # t = 0, 1, 2, 3, 4 s
    assert all(isinstance(s, PolyCollection) and len(s.get_paths()) == 18 for s in snaps)
    alphas = [s.get_facecolor()[0][3] for s in snaps]
    assert alphas == sorted(alphas) and alphas[0] < alphas[-1]
    assert len(_by_gid(fig, "wall")) == len(WALLS)
    # the robot is drawn where it was: the first snapshot's torso box around the first position
    torso = snaps[0].get_paths()[0].vertices
    centre = 0.5 * (torso.min(0) + torso.max(0))
    np.testing.assert_allclose(centre, poses.frames[0, 0, :2], atol=1e-9)


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_link_outlines_are_the_projected_geoms() -> None:
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    q90y = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])
    box = Link("b", "box", (0.1, 0.06, 0.02), 1.0, (0, 0, 0))
    assert _area(plots.link_outline(box, np.zeros(3), q0)) == pytest.approx(0.1 * 0.06)
    assert _area(plots.link_outline(box, np.zeros(3), q90y)) == pytest.approx(0.02 * 0.06)
    r, length = 0.01, 0.04
    cap = Link("c", "capsule", (r, length), 1.0, (0, 0, 0))
    disc = np.pi * r * r
    assert _area(plots.link_outline(cap, np.zeros(3), q0)) == pytest.approx(disc, rel=0.02)
    lying = _area(plots.link_outline(cap, np.zeros(3), q90y))
    assert lying == pytest.approx(2 * r * length + disc, rel=0.02)


def test_write_figures_png_and_pdf(runs: list[Path], tmp_path: Path) -> None:
    written = plots.plot_runs(runs, tmp_path, echo=lambda s: None)
    names = sorted(p.name for p in written)
    assert names == sorted(f"fig{k}.{ext}" for k in "4567" for ext in ("png", "pdf"))
    for p in written:
        head = p.read_bytes()[:8]
        assert head.startswith(b"\x89PNG" if p.suffix == ".png" else b"%PDF")


def test_fig7_only_with_poses(runs: list[Path], tmp_path: Path) -> None:
    said: list[str] = []
    written = plots.plot_runs(runs[:2], tmp_path, figs=("5", "7"), echo=said.append)
    assert sorted(p.name for p in written) == ["fig5.pdf", "fig5.png"]
    assert any("no run file has recorded poses" in s for s in said)


def test_gif_or_a_message(runs: list[Path], tmp_path: Path, monkeypatch) -> None:
    if plots.have_pillow():
        written = plots.write_fig7(runs[2], tmp_path, gif=True, echo=lambda s: None)
        assert (tmp_path / "fig7.gif") in written
        assert (tmp_path / "fig7.gif").read_bytes()[:6] == b"GIF89a"
    monkeypatch.setattr(plots, "have_pillow", lambda: False)
    said: list[str] = []
    written = plots.write_fig7(runs[2], tmp_path / "nogif", gif=True, echo=said.append)
    assert [p.suffix for p in written] == [".png", ".pdf"] and "pillow" in said[0]


def test_reads_a_run_while_it_is_being_written(runs: list[Path]) -> None:
    """`lsf run` holds HDF5's file lock; reading must not fail for it."""
    fd = os.open(runs[1], os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert len(plots.load_run(runs[1]).episodes) == LENGTHS[1]
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- CLI
def test_show_summarises_a_run(runs: list[Path]) -> None:
    res = CliRunner().invoke(cli, ["show", str(runs[1])])
    assert res.exit_code == 0, res.output
    out = res.output
    assert "lsf run maze-sequence --seed 1" in out and "quick" in out
    assert f"{LENGTHS[1]} done / {CONFIGURED} configured" in out
    for task, n in zip(TASKS, (20, 20, 5), strict=True):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(task + " "))
        assert f"{n} episodes" in line and "last R" in line
    eps = plots.load_run(runs[1]).episodes
    last = eps["R"][eps["task"] == b"crawl"][-10:].mean()
    assert f"last R {last:+.4f} (mean of the last 10)" in out
    assert "scratch" in out and "accel" in out and "free" in out
    scratch = next(ln for ln in out.splitlines() if ln.strip().startswith("scratch"))
    assert scratch.split() == ["scratch", "4", "(3", "alive,", "1", "removed)"]  # 0, 1 (gone), 3, 5


def test_plot_command_writes_the_files(runs: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "figs"
    res = CliRunner().invoke(cli, ["plot", *map(str, runs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    for k in "4567":
        for ext in ("png", "pdf"):
            assert (out / f"fig{k}.{ext}").stat().st_size > 0
            assert f"wrote {out / f'fig{k}.{ext}'}" in res.output


def _bad_files(tmp_path: Path, good: Path) -> dict[str, tuple[Path, str]]:
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5\n")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    truncated = tmp_path / "truncated.h5"
    data = good.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    return {
        "missing": (tmp_path / "nope.h5", "no such run file"),
        "text": (text, "not a readable HDF5 file"),
        "foreign": (foreign, "not an lsf run file"),
        "truncated": (truncated, "not a readable HDF5 file"),
    }


@pytest.mark.parametrize("kind", ["missing", "text", "foreign", "truncated"])
@pytest.mark.parametrize("command", ["show", "plot"])
def test_bad_input_exits_2_with_one_line(kind: str, command: str, runs: list[Path],
                                         tmp_path: Path) -> None:
    path, message = _bad_files(tmp_path, runs[0])[kind]
    args = [command, str(path)] if command == "show" else [command, str(runs[0]), str(path),
                                                            "--out", str(tmp_path / "f")]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("Error:")]
    assert len(errors) == 1 and str(path) in errors[0] and message in errors[0]
    assert "Traceback" not in res.output
    assert not (tmp_path / "f").exists()  # nothing written before every file is checked


# ----------------------------------------------------------------------------- what they say
def test_every_figure_names_preset_step_function_runs_and_seeds(
        loaded: list[plots.Run], runs: list[Path], tmp_path: Path) -> None:
    note = "preset smoke, QuickStep, 3 runs (seeds 0-2)"
    for fig in (plots.make_fig4(loaded), plots.make_fig6(loaded)):
        assert fig.axes[0].get_title().endswith(note)
    assert plots.make_fig5(loaded[1]).axes[0].get_title().endswith(
        "(seed 1)\npreset smoke, QuickStep, 1 run (seed 1)")
    assert runsets.seeds_text([0, 1, 2, 3, 7, 9, 10]) == "0-3, 7, 9, 10"


def test_fig5_and_fig4_legends_are_outside_the_axes(loaded: list[plots.Run]) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    for fig in (plots.make_fig5(loaded[0]), plots.make_fig4(loaded)):
        FigureCanvasAgg(fig).draw()
        assert all(ax.get_legend() is None for ax in fig.axes)
        (legend,) = fig.legends
        box = legend.get_window_extent()
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent())  # clear of the data


def test_fig6_band_is_a_bootstrap_ci_across_the_runs(loaded: list[plots.Run]) -> None:
    fig = plots.make_fig6(loaded)
    (band,) = _by_gid(fig, "band")
    assert "95 % bootstrap CI" in band.get_label()
    _, returns = plots.return_matrix(loaded)
    lo, hi = plots.bootstrap_band(returns)
    lo2, hi2 = plots.bootstrap_band(returns)
    np.testing.assert_array_equal(lo, lo2)  # seeded: the same figure every time
    mean = np.nanmean(returns, axis=0)
    short = LENGTHS[1]
    assert np.all(lo <= mean + 1e-12) and np.all(mean <= hi + 1e-12)
    assert np.all(lo[:short] < hi[:short])  # three runs: a real spread
    # where only two runs have the episode, the band spans the two possible means' range
    assert np.all(hi[short:] <= np.nanmax(returns[:, short:], axis=0) + 1e-12)
    one = plots.bootstrap_band(returns[:1])
    assert np.isnan(one[0]).all()  # one run: no band
    assert not _by_gid(plots.make_fig6(loaded[:1]), "band")


def test_fig7_draws_start_and_goal_and_counts_episodes_from_one(
        loaded: list[plots.Run]) -> None:
    poses = plots.load_poses(loaded[2])
    fig = plots.make_fig7(poses, goal=(0.5, 0.5, 0.2), task="maze", caption="preset smoke")
    (start,) = _by_gid(fig, "start")
    np.testing.assert_allclose([start.get_xdata()[0], start.get_ydata()[0]],
                               poses.frames[0, 0, :2])
    (goal,) = _by_gid(fig, "goal")
    assert goal.get_center() == (0.5, 0.5) and goal.get_radius() == 0.2
    title = fig.axes[0].get_title()
    assert title.startswith(f"Fig. 7  Snapshots of episode {poses.episode + 1} (maze")
    assert title.endswith("preset smoke")
    assert not _by_gid(plots.make_fig7(poses), "goal")  # no goal: not a maze episode


def _variant(tmp_path: Path, name: str, **extra) -> Path:
    return make_run(tmp_path / f"{name}.h5", 7, 10, extra=extra)


@pytest.mark.parametrize("extra, difference, mix", [
    ({"physics": {"step_function": "step"}}, "step function (quick vs step)",
     "step function quick, step"),
    ({"preset": "paper"}, "preset (smoke vs paper)", "preset paper, smoke"),
    ({"task": "crawl"}, "task (maze vs crawl)", "task crawl, maze"),
])
def test_plot_refuses_to_mix_runs(extra: dict, difference: str, mix: str, runs: list[Path],
                                  tmp_path: Path) -> None:
    other = _variant(tmp_path, "other", **extra)
    res = CliRunner().invoke(cli, ["plot", str(runs[0]), str(other), "--out",
                                   str(tmp_path / "f")])
    assert res.exit_code == 2, res.output
    (line,) = [ln for ln in res.output.splitlines() if ln.strip()]
    assert line.startswith(f"Error: {runs[0]} and {other} differ in {difference}")
    assert "--allow-mixed" in line and not (tmp_path / "f").exists()
    with pytest.raises(plots.MixedRuns, match="differ in"):
        plots.check_comparable([runs[0], other])  # the same check for `lsf compare`
    assert plots.check_comparable([runs[0], other], allow_mixed=True) == [mix]


def test_plot_refuses_one_run_twice(runs: list[Path], tmp_path: Path) -> None:
    copy = tmp_path / "copy.h5"
    copy.write_bytes(runs[0].read_bytes())
    for twice, what in (([runs[0], runs[0]], "the same file"),
                        ([runs[0], copy], "files of the same run (seed 0)")):
        res = CliRunner().invoke(cli, ["plot", *map(str, twice), "--out", str(tmp_path / "f")])
        assert res.exit_code == 2, res.output
        assert f"{twice[0]} and {twice[1]} are {what}" in res.output
    assert plots.check_comparable(runs) == []


def test_allow_mixed_writes_the_mix_into_every_title(runs: list[Path], tmp_path: Path) -> None:
    other = _variant(tmp_path, "other", physics={"step_function": "step"})
    out = tmp_path / "f"
    res = CliRunner().invoke(cli, ["plot", str(runs[2]), str(other), str(runs[2]),
                                   "--allow-mixed", "--out", str(out)])
    assert res.exit_code == 0, res.output
    said: list[str] = []
    mix = plots.check_comparable([runs[2], other, runs[2]], allow_mixed=True)
    assert mix == ["step function quick, step", "duplicate runs"]
    figs = {"4": plots.make_fig4, "6": plots.make_fig6}
    loaded = [plots.load_run(p) for p in (runs[2], other)]
    for make in figs.values():
        note = runsets.caption(plots.run_ids(loaded), mix)
        assert note.startswith("MIXED: step function quick, step; duplicate runs | ")
        assert make(loaded, note=note).axes[0].get_title().endswith(note)
    for name in ("fig4", "fig5", "fig6", "fig7"):
        assert (out / f"{name}.png").exists(), said


def test_bench_learn_warns_when_first_and_last_windows_overlap(runs: list[Path]) -> None:
    res = CliRunner().invoke(cli, ["bench", "learn", str(runs[1]), "--window", "30"])
    assert res.exit_code == 0, res.output
    warning = (f"warning: only {LENGTHS[1]} episodes: the first and last 30-episode windows "
               f"overlap (15 episodes in both); give --window {LENGTHS[1] // 2} or less")
    assert warning in res.stderr
    res = CliRunner().invoke(cli, ["bench", "learn", str(runs[1]), "--window", "20"])
    assert res.exit_code == 0 and "warning" not in res.stderr

"""`lsf render` (experiments/analysis/render.py): an episode's recorded poses as a GIF of two views,
from float64 poses (`--record-poses` before float32) and float32 ones; one-line errors."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from experiments.analysis.render import load_episode, render_episode, render_frames, side_frame
from experiments.analysis.topview import body_outlines
from experiments.run.runfile import Recorder
from lsf_cli.main import cli
from robot.model import HUMANOID
from robot.sim import Simulator

N_FRAMES = 12  # 1.1 s of poses every 0.1 s


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    """Real body poses: the robot lying, then flailing with its arms (every 0.1 s)."""
    sim = Simulator()
    sim.reset("lying")
    out = [sim.body_poses()]
    q = np.array(HUMANOID.pose("lying").q)
    for k in range(N_FRAMES - 1):
        q[1] = q[4] = 2.6 - 0.3 * (k % 4)
        sim.step_control(q, 500)
        out.append(sim.body_poses())
    return np.asarray(out)


def _run_file(path, frames: np.ndarray, dtype: str, episodes=(0, 1, 2), posed=1):
    """A run file with an episodes table and the poses of episode ``posed`` in ``dtype``."""
    with Recorder.create(path, {"task": "crawl", "physics": {"step_function": "quick"}}) as rec:
        for ep in episodes:
            rec.append("episodes", {"episode": ep, "task": "crawl", "return": 12.5 + ep,
                                    "R": 0.625, "duration": 1.1})
        rec.add_poses(posed, frames, 0.1, [])
        if dtype == "float32":  # as `lsf run` records them now
            ds = rec.f[f"poses/ep{posed}"]
            attrs = dict(ds.attrs)
            del rec.f[f"poses/ep{posed}"]
            new = rec.f.create_dataset(f"poses/ep{posed}", data=frames.astype(np.float32),
                                       compression="gzip", shuffle=True)
            new.attrs.update(attrs)
    return path


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_render_writes_a_gif_of_two_views(tmp_path, frames, dtype) -> None:
    run = _run_file(tmp_path / "run.h5", frames, dtype)
    with h5py.File(run) as f:
        assert f["poses/ep1"].dtype == np.dtype(dtype)
    out = render_episode(run, tmp_path / "ep1.gif", episode=1)
    im = Image.open(out)
    assert im.n_frames == N_FRAMES
    assert im.info["duration"] == 100  # real time: 0.1 s of episode per frame
    assert out.stat().st_size < 2_000_000
    # frames differ (the arms move), and the two halves (the views) both draw the robot
    im.seek(0)
    first = np.asarray(im.convert("RGB"))
    im.seek(N_FRAMES - 2)
    later = np.asarray(im.convert("RGB"))
    assert (first != later).any()
    w = first.shape[1]
    robot_blue = np.array([0x1F, 0x4E, 0x79])  # the torso's colour
    for half in (first[:, : w // 2], first[:, w // 2:]):
        assert (np.abs(half.astype(int) - robot_blue).sum(axis=2) < 30).sum() > 20


def test_float32_and_float64_poses_give_the_same_frames(tmp_path, frames) -> None:
    a = render_frames(*load_episode(_run_file(tmp_path / "a.h5", frames, "float64"), 1))
    b = render_frames(*load_episode(_run_file(tmp_path / "b.h5", frames, "float32"), 1))
    assert len(a) == len(b) == N_FRAMES
    # float32 moves a pose by < 1e-7 m: at 72 dpi no outline moves by a whole pixel, bar edges
    differing = np.mean([np.mean(x != y) for x, y in zip(a, b, strict=True)])
    assert differing < 0.002


def test_side_view_is_the_x_z_projection(frames) -> None:
    """The side view draws each link at its (x, z): Fig. 7's outlines of the turned frame."""
    turned = side_frame(frames[0])
    np.testing.assert_allclose(turned[:, 0], frames[0][:, 0])
    np.testing.assert_allclose(turned[:, 1], frames[0][:, 2])
    outlines = body_outlines(turned)
    for link, outline, row in zip(HUMANOID.links, outlines, frames[0], strict=True):
        centre = outline.mean(axis=0)
        assert abs(centre[1] - row[2]) < max(link.size) + 1e-9  # around the link's height
    assert min(o[:, 1].min() for o in outlines) > -0.01  # nothing far below the floor


def test_cli_render_and_its_errors(tmp_path, frames) -> None:
    run = _run_file(tmp_path / "run.h5", frames, "float32")
    runner = CliRunner()
    res = runner.invoke(cli, ["render", str(run), "--episode", "1", "--out",
                              str(tmp_path / "x.gif"), "--fps", "5"])
    assert res.exit_code == 0, res.output
    assert Image.open(tmp_path / "x.gif").n_frames == 6  # every other pose
    res = runner.invoke(cli, ["render", str(run)])  # default: the last posed episode
    assert res.exit_code == 0 and (tmp_path / "run-ep1.gif").exists()
    bad = [
        (["--episode", "2"], "no poses recorded for episode 2; recorded: 1"),
        (["--out", str(tmp_path / "x.png")], "give a .gif or .mp4 file name"),
        (["--episode", "-1"], "episodes count from 0"),
    ]
    if shutil.which("ffmpeg") is None:
        bad.append((["--out", str(tmp_path / "x.mp4")], "an MP4 needs ffmpeg"))
    for args, message in bad:
        res = runner.invoke(cli, ["render", str(run), *args])
        assert res.exit_code == 2 and message in res.output, res.output
        assert len(res.output.strip().splitlines()) == 1
    res = runner.invoke(cli, ["render", str(tmp_path / "missing.h5")])
    assert res.exit_code == 2 and "no such run file" in res.output
    empty = tmp_path / "empty.h5"
    Recorder.create(empty, {"task": "crawl"}).close()
    res = runner.invoke(cli, ["render", str(empty)])
    assert res.exit_code == 2 and "no poses recorded; run with" in res.output


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed")
def test_render_mp4(tmp_path, frames) -> None:
    out = render_episode(_run_file(tmp_path / "run.h5", frames, "float32"), tmp_path / "e.mp4")
    assert out.stat().st_size > 1000


@pytest.mark.integration
def test_render_an_lsf_run_file(tmp_path) -> None:
    """End to end: `lsf run` records the poses (float32, as it does by default now), `lsf render`
    animates them."""
    run = tmp_path / "smoke.h5"
    runner = CliRunner()
    res = runner.invoke(cli, ["run", "crawl", "--preset", "smoke", "--ls", "scratch", "--dof",
                              "3", "--episodes", "2", "--record-poses", "1", "--out", str(run)])
    assert res.exit_code == 0, res.output
    with h5py.File(run) as f:
        assert f["poses/ep1"].dtype == np.float32
        n = f["poses/ep1"].shape[0]
    res = runner.invoke(cli, ["render", str(run), "--episode", "1", "--out",
                              str(tmp_path / "ep1.gif")])
    assert res.exit_code == 0, res.output
    assert Image.open(tmp_path / "ep1.gif").n_frames == n

"""`lsf reproduce` owns its runs (issue 12 item 2), with real processes: SIGTERM, SIGINT and SIGHUP
to its pid stop every worker after its episode in progress, checkpointed; a second signal stops
them at once; workers die with their parent if it is SIGKILLed; no process of the run survives,
checked pid by pid; the stopped runs resume bit-identically.

Every test kills whatever it started that is still alive when it ends, so that a failure leaves
no orphan either."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from experiments.parallel.jobs import checkpoint_done, episode_rows
from experiments.run.runfile import read_table

pytestmark = pytest.mark.integration

LSF = [sys.executable, "-m", "lsf_cli.main"]
SEEDS = (0, 1)
EPISODES = 8  # per run: short, so that the whole test is a few smoke runs
START_TIMEOUT = 120.0  # [s] for both workers to record an episode (a loaded 2-core machine)
STOP_TIMEOUT = 60.0  # [s] the bound: no process of the run alive after it
TIMING = ("wall_s", "ode_s")


def _ppid_and_state(pid: int) -> tuple[int, str] | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None
    return int(fields[1]), fields[0]


def descendants(pid: int) -> set[int]:
    """Every living process below ``pid`` (children, their children, ...)."""
    parents: dict[int, int] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            info = _ppid_and_state(int(name))
            if info is not None and info[1] != "Z":
                parents[int(name)] = info[0]
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def workers(pids: set[int]) -> set[int]:
    """The run workers among ``pids`` (not multiprocessing's resource tracker)."""
    found = set()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if b"spawn_main" in f.read():
                    found.add(pid)
        except OSError:
            continue
    return found


def alive(pid: int) -> bool:
    info = _ppid_and_state(pid)
    return info is not None and info[1] != "Z"


def wait_until(predicate, timeout: float, every: float = 0.2) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(every)
    return predicate()


class Reproduce:
    """`lsf reproduce` of the smoke maze seeds 0-1, two at a time, as a real process."""

    def __init__(self, out: Path, episodes: int = EPISODES, extra: tuple[str, ...] = ()) -> None:
        self.out = out
        self.proc = subprocess.Popen(
            [*LSF, "reproduce", "--preset", "smoke", "--seeds", "0-1", "--jobs", "2",
             "--episodes", str(episodes), "--out", str(out / "runs"),
             "--figures", str(out / "figures"), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        self.seen: set[int] = set()  # every process of the run ever seen

    def look(self) -> set[int]:
        self.seen |= descendants(self.proc.pid)
        return self.seen

    def rows(self, seed: int) -> int:
        saved = episode_rows(self.out / "runs" / f"maze-s{seed}.h5")
        return saved[1] if saved else 0

    def wait_running(self) -> None:
        """Until every run has recorded an episode (so its runner handles signals)."""
        ok = wait_until(lambda: bool(self.look()) and all(self.rows(s) >= 1 for s in SEEDS)
                        or self.proc.poll() is not None, START_TIMEOUT)
        assert ok and self.proc.poll() is None, self.output()
        self.look()

    def output(self) -> str:
        if self.proc.poll() is None:
            return "(running)"
        return self.proc.stdout.read() if self.proc.stdout else ""

    def kill_all(self) -> None:
        for pid in {self.proc.pid, *self.look()}:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        self.proc.wait()
        if self.proc.stdout:
            self.proc.stdout.close()


@contextmanager
def reproduce(out: Path, episodes: int = EPISODES,
              extra: tuple[str, ...] = ()) -> Iterator[Reproduce]:
    r = Reproduce(out, episodes, extra)
    try:
        yield r
    finally:
        r.kill_all()


def assert_no_process_left(r: Reproduce, timeout: float = STOP_TIMEOUT) -> None:
    gone = wait_until(lambda: not any(alive(p) for p in r.seen | {r.proc.pid}), timeout)
    assert gone, f"still alive: {[p for p in r.seen if alive(p)]}"


def same_rows(a: Path, b: Path) -> None:
    ta, tb = read_table(a), read_table(b)
    assert len(ta) == len(tb)
    for col in ta.dtype.names:
        if col not in TIMING:
            assert np.array_equal(ta[col], tb[col]), col


# ----------------------------------------------------------------------------- tests
def test_sigterm_stops_every_worker_and_the_runs_resume_bit_identically(tmp_path: Path) -> None:
    with reproduce(tmp_path / "a") as r:
        r.wait_running()
        assert len(r.seen) >= 2  # two workers (and multiprocessing's resource tracker)
        t0 = time.monotonic()
        os.kill(r.proc.pid, signal.SIGTERM)
        rc = r.proc.wait(STOP_TIMEOUT)
        out = r.output()
        assert rc == 128 + signal.SIGTERM, out
        assert_no_process_left(r, STOP_TIMEOUT - (time.monotonic() - t0))
    assert "SIGTERM: the running runs stop after their episode in progress" in out
    assert "stopped on SIGTERM, checkpointed; rerun to resume them" in out
    runs = tmp_path / "a" / "runs"
    for seed in SEEDS:
        path = runs / f"maze-s{seed}.h5"
        done = episode_rows(path)[1]
        assert 1 <= done < EPISODES, out
        assert checkpoint_done(path) == done  # the episode in progress was kept, checkpointed
        assert f"s{seed} stopped" in out
    with reproduce(tmp_path / "a") as again:
        assert again.proc.wait(START_TIMEOUT) == 0, again.output()
    with reproduce(tmp_path / "ref") as ref:
        assert ref.proc.wait(START_TIMEOUT) == 0, ref.output()
    for seed in SEEDS:
        same_rows(runs / f"maze-s{seed}.h5", tmp_path / "ref" / "runs" / f"maze-s{seed}.h5")


@pytest.mark.parametrize("sig", [  # SIGHUP takes SIGINT's path (experiments/parallel/stopping.py)
    signal.SIGINT, pytest.param(signal.SIGHUP, marks=pytest.mark.slow)])
def test_sigint_and_sighup_to_the_pid_stop_the_workers(sig: int, tmp_path: Path) -> None:
    with reproduce(tmp_path, episodes=36) as r:
        r.wait_running()
        os.kill(r.proc.pid, sig)
        rc = r.proc.wait(STOP_TIMEOUT)
        out = r.output()
        assert rc == 128 + sig, out
        assert_no_process_left(r)
    for seed in SEEDS:
        path = tmp_path / "runs" / f"maze-s{seed}.h5"
        assert checkpoint_done(path) == episode_rows(path)[1] < 36, out


def test_a_second_signal_stops_the_workers_at_once(tmp_path: Path) -> None:
    with reproduce(tmp_path, episodes=36) as r:
        r.wait_running()
        # The workers are held (SIGSTOP) so that no episode in progress can end, however late
        # the second signal comes on a loaded machine: only "at once" (SIGKILL) stops them then.
        held = workers(r.seen)
        assert len(held) == len(SEEDS)
        for pid in held:
            os.kill(pid, signal.SIGSTOP)
        os.kill(r.proc.pid, signal.SIGINT)
        time.sleep(1.0)  # two looks of the loop (POLL 0.5 s): the first request forwarded
        os.kill(r.proc.pid, signal.SIGTERM)
        rc = r.proc.wait(20.0)
        out = r.output()
        assert rc == 128 + signal.SIGINT, out
        assert_no_process_left(r, 10.0)
    assert "stopping the runs at once" in out, out


def test_workers_die_with_their_parent_on_sigkill(tmp_path: Path) -> None:
    with reproduce(tmp_path, episodes=36) as r:
        r.wait_running()
        os.kill(r.proc.pid, signal.SIGKILL)
        r.proc.wait(10.0)
        assert_no_process_left(r)
    for seed in SEEDS:  # each orphan stopped as on Ctrl-C: its last episode checkpointed
        path = tmp_path / "runs" / f"maze-s{seed}.h5"
        assert checkpoint_done(path) == episode_rows(path)[1] < 36


@pytest.mark.slow
@pytest.mark.ray
def test_sigterm_cancels_the_ray_tasks(tmp_path: Path) -> None:
    """`--ray local`: the first SIGTERM cancels the tasks without force (each run finishes its
    episode, checkpointed), the local Ray cluster is shut down: nothing of the run is left."""
    with reproduce(tmp_path, episodes=36, extra=("--ray", "local")) as r:
        r.wait_running()
        os.kill(r.proc.pid, signal.SIGTERM)
        rc = r.proc.wait(STOP_TIMEOUT)
        out = r.output()
        assert rc == 128 + signal.SIGTERM, out
        assert_no_process_left(r)
    for seed in SEEDS:
        path = tmp_path / "runs" / f"maze-s{seed}.h5"
        assert checkpoint_done(path) == episode_rows(path)[1] < 36, out


def test_a_signal_while_the_workers_start_stops_them_too(tmp_path: Path) -> None:
    """SIGTERM as soon as the workers exist (still importing, not ready for signals): each is
    asked once it is ready, and stops (before its run starts, or after its first episode)."""
    with reproduce(tmp_path, episodes=36) as r:
        assert wait_until(lambda: len(workers(r.look())) >= 2 or r.proc.poll() is not None,
                          START_TIMEOUT, every=0.05), r.output()
        os.kill(r.proc.pid, signal.SIGTERM)
        rc = r.proc.wait(STOP_TIMEOUT)
        out = r.output()
        assert rc == 128 + signal.SIGTERM, out
        assert_no_process_left(r)
    assert all(f"s{seed} stopped" in out for seed in SEEDS), out

"""Runs of `lsf reproduce` as Ray tasks: one task of one CPU per run, calling the same
:func:`experiments.parallel.worker.run_seed` as a worker process and writing the same files (the
output directory must be on a file system every node sees, at the same path).

Stop requests (:class:`experiments.parallel.stopping.StopSignals`) cancel the tasks: the first
without force (Ray interrupts the task's main thread as a SIGINT would: the runner finishes the
episode in progress, checkpoints and stops), the second with force (Ray kills the task's worker).
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Sequence
from typing import Any

from experiments.parallel.jobs import Job, JobResult, RunStopped
from experiments.parallel.pool import Tracker
from experiments.parallel.stopping import POLL, StopSignals
from experiments.parallel.worker import BLAS_ENV, run_seed

#: Object store of a Ray cluster started here (``ray_address="local"``): the tasks pass only
#: small results (the run files go to disk), so far below Ray's default of 30% of the memory.
LOCAL_OBJECT_STORE = 100 * 1024**2
CONNECT_TIMEOUT = 5.0  # seconds to reach a Ray head given as HOST:PORT
STOP_GRACE = 600.0  # [s] to wait for cancelled tasks before leaving them to Ray


class RayUnavailable(RuntimeError):
    """Ray is not installed, or the cluster cannot be reached: one line saying which."""


def ray_module() -> Any:
    try:
        import ray
    except ImportError:
        raise RayUnavailable("Ray is not installed: pip install -r requirements-ray.txt (the "
                             "pinned ray; or pip install '.[ray]')") from None
    return ray


def _check_reachable(address: str) -> None:
    """A HOST:PORT head must answer on TCP (else ray.init retries for minutes)."""
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayUnavailable(f"Ray address {address!r}: give auto, local or HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT).close()
    except OSError as e:
        raise RayUnavailable(f"no Ray cluster at {address} ({e.strerror or e}): start one with "
                             "`ray start --head` there, or check the address") from None


def ray_connect(address: str, num_cpus: int | None = None) -> bool:
    """Connect to Ray (``auto``, ``HOST:PORT``) or start a local cluster (``local``, with
    ``num_cpus``); True if this call connected (the caller then shuts it down)."""
    ray = ray_module()
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": False}
    if address == "local":
        kw.update(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                  object_store_memory=LOCAL_OBJECT_STORE)
    elif address != "auto":
        _check_reachable(address)
    try:
        ray.init(address=address, **kw)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as e:
        if address == "auto" and isinstance(e, ConnectionError):
            raise RayUnavailable("no running Ray cluster found (--ray auto): start one with "
                                 "`ray start --head`, or give its HOST:PORT") from None
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise RayUnavailable(f"cannot use Ray at {address}: {first}") from None
    return True


def _result(ray: Any, ref: Any) -> JobResult:
    try:
        return ray.get(ref)
    except ray.exceptions.TaskCancelledError:
        raise RunStopped("its Ray task was cancelled; a rerun resumes it from its last "
                         "checkpoint") from None
    except ray.exceptions.RayTaskError as e:
        cause = e.cause if isinstance(getattr(e, "cause", None), BaseException) else e
        raise cause from None


def run_ray(jobs: Sequence[Job], tracker: Tracker, stop: StopSignals) -> None:
    """One Ray task per run (Ray connected), until all are done or ``stop`` says."""
    ray = ray_module()
    task = ray.remote(num_cpus=1, runtime_env={"env_vars": BLAS_ENV})(run_seed)
    refs = {task.remote(job): job.key for job in jobs}
    for key in refs.values():
        tracker.started(key)
    pending = list(refs)
    announced = 0
    try:
        while pending:
            line = stop.announce(announced)
            if line:
                tracker.echo(line)
                for ref in pending:
                    ray.cancel(ref, force=stop.count >= 2)
                announced = stop.count
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=POLL)
            for ref in done:
                tracker.finished(refs[ref], lambda ref=ref: _result(ray, ref))
            tracker.maybe_status()
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise

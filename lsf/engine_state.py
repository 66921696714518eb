"""Saving and restoring the fusion engine (Fusion.state_dict / load_state_dict): plain arrays and
JSON, so that a checkpoint is plain HDF5. The engine hands over its task states and counters."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from lsf.config import LearnerConfig
from lsf.learners.dyna import DynaConfig, DynaMG
from lsf.learners.ngnet import NGnet
from lsf.module import BehaviorModule, DynaModule, WfDcobModule
from lsf.stats import RewardStats
from lsf.strategies.base import LS_ACCEL, LS_FREE, LS_PLANNING
from lsf.strategies.hierarchy import HSpace
from lsf.strategies.planning import planning_qlambda
from lsf.strategies.scratch import qlambda_config
from lsf.task_state import TaskState, planning_task

#: the engine's counters, in the order load returns them
COUNTERS = ("next_id", "next_h", "episode_index", "selection_event")


def save(states: Mapping[str, TaskState], counters: Mapping[str, int]) -> dict[str, np.ndarray]:
    """The engine's state: per task its counters, pool, H spaces and recent episodes; per
    module its meta, statistics and policy arrays; the engine's ``counters`` (COUNTERS)."""
    out: dict[str, Any] = {}
    for name, st in states.items():
        info = {"n_t": st.n_t, "current": None if st.current is None else st.current.id,
                "pool": [b.id for b in st.pool],
                "h_spaces": [[h.name, list(h.actions), list(h.durations)]
                             for h in st.h_spaces],
                "recent": [list(r) for r in st.recent]}
        out[f"tasks/{name}"] = np.array(json.dumps(info).encode())
        for b in st.pool:
            meta = {"id": b.id, "task": b.task, "ls": b.ls, "src": b.src,
                    "u_space": b.u_space, "x_space": b.x_space, "created": b.created,
                    "tau0": b.tau0}
            out[f"modules/{b.id}/meta"] = np.array(json.dumps(meta).encode())
            for k, v in b.stats.state_dict().items():
                out[f"modules/{b.id}/stats/{k}"] = v
            for k, v in b.policy.state_dict().items():
                out[f"modules/{b.id}/policy/{k}"] = v
    out["engine"] = np.array(json.dumps({k: counters[k] for k in COUNTERS}).encode())
    return out

def load(state: Mapping[str, np.ndarray], states: Mapping[str, TaskState],
         learner: LearnerConfig, dyna: DynaConfig) -> tuple[dict[str, int], bool]:
    """Restore what :func:`save` wrote into ``states``; returns the engine's counters and
    whether a task's recent episodes were missing (a checkpoint from before calibration)."""
    counters = json.loads(bytes(state["engine"]).decode())
    recent_missing = False
    for name, st in states.items():
        info = json.loads(bytes(state[f"tasks/{name}"]).decode())
        st.n_t = info["n_t"]
        # H spaces saved before calibration have no durations: the configured ones
        st.h_spaces = [HSpace(h[0], tuple(h[1]), tuple(h[2]) if len(h) > 2 else ())
                       for h in info["h_spaces"]]
        st.recent = [(float(t), float(d), float(w)) for t, d, w in info.get("recent", [])]
        recent_missing = recent_missing or "recent" not in info
        st.pool = [_load_module(state, i, st, learner, dyna) for i in info["pool"]]
        by_id = {b.id: b for b in st.pool}
        st.current = None if info["current"] is None else by_id[info["current"]]
    return {k: int(counters[k]) for k in COUNTERS}, recent_missing

def _load_module(state: Mapping[str, np.ndarray], mid: int, st: TaskState,
                 learner: LearnerConfig, dyna: DynaConfig) -> BehaviorModule:
    """One saved behavior module of task ``st``."""
    meta = json.loads(bytes(state[f"modules/{mid}/meta"]).decode())
    prefix = f"modules/{mid}/"
    sub = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    stats = RewardStats.zero()
    stats.load_state_dict({k[6:]: v for k, v in sub.items() if k.startswith("stats/")})
    pol = {k[7:]: v for k, v in sub.items() if k.startswith("policy/")}
    transfer = meta["ls"] in (LS_ACCEL, LS_FREE)
    qcfg = qlambda_config(learner, transfer=transfer)
    if meta["ls"] == LS_PLANNING:
        qcfg = planning_qlambda(learner, dyna)
        h = st.h_space(meta["u_space"])
        bfs = NGnet.from_state_dict({k[4:]: v for k, v in pol.items() if k.startswith("bfs/")})
        policy: Any = DynaModule(bfs, DynaMG(len(h.actions), bfs.K, dyna, qcfg),
                                 h.actions, planning_task(st.task).observe_state)
        policy.load_state_dict(pol)
    else:
        policy = WfDcobModule.from_state_dict(pol, qcfg)
    return BehaviorModule(meta["id"], meta["task"], meta["ls"], meta["src"], meta["u_space"],
                          meta["x_space"], policy, stats, meta["created"], meta["tau0"])

"""Gymnasium ids of lsf's tasks: ``import lsf.envs`` registers ``lsf/HumanoidCrawl-v0``,
``lsf/HumanoidTurnLeft-v0`` and ``lsf/HumanoidTurnRight-v0`` (the environments: tasks.envs).

Imported before numpy, it pins the arithmetic as `lsf` does (lsf/arithmetic.py); after numpy it
cannot, and warns once that results are portable only to machines like this one."""

import warnings

from lsf.arithmetic import notice_once, set_up

if not set_up().pinned and (_notice := notice_once()):
    warnings.warn(_notice, RuntimeWarning, stacklevel=2)

from tasks.envs import ENV_IDS, HumanoidTaskEnv, register_envs  # noqa: E402

register_envs()

__all__ = ["ENV_IDS", "HumanoidTaskEnv", "register_envs"]

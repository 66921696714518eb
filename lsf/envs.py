"""Gymnasium ids of lsf's tasks: ``import lsf.envs`` registers ``lsf/HumanoidCrawl-v0``,
``lsf/HumanoidTurnLeft-v0`` and ``lsf/HumanoidTurnRight-v0`` (the environments: tasks.envs)."""

from tasks.envs import ENV_IDS, HumanoidTaskEnv, register_envs

register_envs()

__all__ = ["ENV_IDS", "HumanoidTaskEnv", "register_envs"]

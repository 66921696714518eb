"""The ODE humanoid: model description, simulator, DoF configurations."""

from robot.dof import DofConfig, dof_config, freeing
from robot.model import HUMANOID, Model
from robot.sim import SimConfig, SimulationDiverged, Simulator

__all__ = [
    "HUMANOID",
    "DofConfig",
    "Model",
    "SimConfig",
    "SimulationDiverged",
    "Simulator",
    "dof_config",
    "freeing",
]

"""Type-checking only: the implementations speak the protocols of lsf.protocols (mypy checks
this module; nothing imports it, so the protocols import none of their implementations)."""

from __future__ import annotations

from lsf.dyna_module import DynaModule
from lsf.engine import Fusion
from lsf.module import WfDcobModule
from lsf.protocols import Agent, MotorPolicy, PlanningPolicy, PlanningTask
from lsf.single_ls import SingleLS
from tasks.maze import Maze


def conforms(fusion: Fusion, single: SingleLS, wf: WfDcobModule, dyna: DynaModule,
             maze: Maze) -> tuple[Agent, Agent, MotorPolicy, PlanningPolicy, PlanningTask]:
    """Each argument as the protocol it must speak (a mypy error here names what it lacks)."""
    return fusion, single, wf, dyna, maze

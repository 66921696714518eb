"""Old name of :mod:`experiments.runfile`, the one module that writes and reads run files."""

from experiments.runfile import *  # noqa: F403
from experiments.runfile import (  # noqa: F401
    EPISODE_DTYPE,
    MODULE_DTYPE,
    SCHEMA,
    SELECTION_DTYPE,
    TABLES,
    PoseRecord,
    Recorder,
    RecordError,
    git_commit,
    open_run,
    poses_in,
    read_config,
    read_poses,
    read_table,
    versions,
)

"""The run file: the one package that writes and reads it. One HDF5 file per run: attributes, and
tables appended and flushed per episode.

- attributes: ``config`` (the fully resolved config, JSON), ``versions`` (JSON), ``git_commit``,
  ``command``, ``step_function``, ``schema``, ``resumes`` (JSON: every resume's command, episode,
  commit and arithmetic), ``branch`` (JSON, a branched run only: the source run, episode, commit
  and arithmetic), ``arithmetic`` (JSON: the start's arithmetic fingerprint,
  :mod:`~experiments.run.runfile.arithmetic`; absent in runs made before: "unknown");
- ``episodes``: one row per episode (see EPISODE_DTYPE);
- ``modules``: one row per behavior module ever kept (removed episode −1 while alive);
- ``selection``: one row per (selection event, candidate module) with its UCB and probability;
- ``evaluations`` (schema 2): one row per greedy evaluation episode of the maze stage;
- ``subtasks`` (schema 2): one row per subtask execution (a maze-level action);
- ``poses/ep<episode>`` (optional, Fig. 7): body poses (n, 18, 7) with attributes ``dt`` and
  ``walls`` (JSON top-view segments), by ``Recorder.add_poses``.

Parts: :mod:`~experiments.run.runfile.schema` (columns, provenance),
:mod:`~experiments.run.runfile.writer`
(:class:`Recorder`), :mod:`~experiments.run.runfile.reader` (open, read, inspect).
"""

from experiments.run.runfile.reader import (
    HDF5_SIGNATURE,
    PoseRecord,
    RecordError,
    RunFileState,
    attr_json,
    episodes_consistent,
    held_by_writer,
    inspect_run_file,
    open_run,
    poses_in,
    read_config,
    read_poses,
    read_table,
    table_in,
)
from experiments.run.runfile.schema import (
    EPISODE_DTYPE,
    EVALUATION_DTYPE,
    MODULE_DTYPE,
    REQUIRED_TABLES,
    SCHEMA,
    SCHEMAS_READ,
    SELECTION_DTYPE,
    SUBTASK_DTYPE,
    TABLES,
    WRITER,
    git_commit,
    versions,
)
from experiments.run.runfile.writer import Recorder, RunWriteError

__all__ = [
    "EPISODE_DTYPE", "EVALUATION_DTYPE", "HDF5_SIGNATURE", "MODULE_DTYPE", "REQUIRED_TABLES",
    "SCHEMA", "SCHEMAS_READ", "SELECTION_DTYPE", "SUBTASK_DTYPE", "TABLES", "WRITER",
    "PoseRecord", "RecordError", "Recorder", "RunFileState", "RunWriteError", "attr_json",
    "episodes_consistent", "git_commit", "held_by_writer", "inspect_run_file", "open_run",
    "poses_in", "read_config", "read_poses", "read_table", "table_in", "versions",
]

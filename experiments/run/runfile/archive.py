"""A finished run file copied for the repository (bench/results/paper-quick/collect.sh): the
same groups, datasets (values, dtypes, shapes, chunks, maxshapes) and attributes, with every
chunked dataset gzip-compressed. The writer appends its tables uncompressed, episode by
episode; compressed, a maze branch with short subtasks (some 40 000 executions) is a third of
its size, under the repository's 5 MB bound (tests/test_repo.py). HDF5's own h5repack does the
same, but is not among this project's dependencies."""

from __future__ import annotations

from pathlib import Path

import h5py

from experiments.run.runfile.reader import open_run

GZIP_LEVEL = 4


def archive_copy(src: Path, dst: Path) -> None:
    """Write run file ``src`` to ``dst`` (a new file) with its chunked datasets compressed.
    Raises RecordError for a file that is not a run file, FileExistsError if ``dst`` exists."""
    with open_run(src) as s, h5py.File(dst, "x") as d:
        d.attrs.update(s.attrs)

        def copy(name: str, obj: h5py.Group | h5py.Dataset) -> None:
            if isinstance(obj, h5py.Dataset):
                kw = (dict(chunks=obj.chunks, maxshape=obj.maxshape, compression="gzip",
                           compression_opts=GZIP_LEVEL, shuffle=True) if obj.chunks else {})
                out = d.create_dataset(name, data=obj[()], **kw)
            else:
                out = d.require_group(name)
            out.attrs.update(obj.attrs)

        s.visititems(copy)

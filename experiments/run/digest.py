"""SHA-256 digests of what an HDF5 checkpoint holds, so that damage is caught and named.

Every dataset (with its attributes), the metadata attribute and the episode count are hashed as
read back from the file (name, dtype, shape, bytes), so writer and reader hash the same thing;
fletcher32 alone could not cover scalars and attributes.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import h5py
import numpy as np


def digest(name: str, value: Any) -> str:
    """SHA-256 of a dataset or attribute value as read back from HDF5 (name, dtype, shape,
    bytes), so that writer and reader hash the same thing."""
    a = np.asarray(value)
    h = hashlib.sha256()
    h.update(name.encode())
    h.update(b"\0" + a.dtype.str.encode() + b"\0" + repr(a.shape).encode() + b"\0")
    if a.dtype.kind == "O":
        for x in a.ravel():
            h.update(x if isinstance(x, bytes) else str(x).encode())
            h.update(b"\0")
    else:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def datasets(f: h5py.File) -> dict[str, h5py.Dataset]:
    out: dict[str, h5py.Dataset] = {}

    def visit(name: str, obj: h5py.HLObject) -> None:
        if isinstance(obj, h5py.Dataset):
            out[name] = obj

    f.visititems(visit)
    return out


def digests(f: h5py.File) -> dict[str, str]:
    """Digests of everything a checkpoint holds: every dataset (with its attributes), the
    metadata and the episode count."""
    out = {"attrs/meta": digest("meta", f.attrs["meta"]),
           "attrs/episodes_done": digest("episodes_done", f.attrs["episodes_done"])}
    for name, ds in datasets(f).items():
        d = digest(name, ds[()])
        for key in sorted(ds.attrs):
            d = hashlib.sha256((d + key + digest(key, ds.attrs[key])).encode()).hexdigest()
        out[name] = d
    return out


def verify(f: h5py.File) -> str:
    """'' if every digest matches, else what failed."""
    try:
        stored = json.loads(f.attrs["digests"])
    except (KeyError, ValueError, TypeError):
        return "its checksums are missing or unreadable"
    now = digests(f)
    bad = sorted(k for k in set(stored) | set(now) if stored.get(k) != now.get(k))
    if bad:
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        return f"checksum mismatch in {bad[0]}{more}"
    return ""

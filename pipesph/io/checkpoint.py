"""Checkpoints: the full state and the resolved pipeline in one HDF5 file (h5py).

Written atomically (a temporary file renamed over the old one), so a kill during a
write leaves the previous checkpoint intact (and at most a ``<name>.<pid>.tmp`` file, which
:func:`stale_temporaries` finds). Layout: ``/fields/<name>`` datasets (particle order as
in memory, so a resumed run repeats the same arithmetic bit for bit), ``/scalars`` attributes,
``/box/{lo,hi,periodic}``, and root attributes ``ndim``, ``real``, ``n`` and ``pipeline``
(the resolved pipeline TOML).
"""
from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from ..engine.state import Box, State

FORMAT_VERSION = 1


def save_checkpoint(path, state: State, pipeline_toml: str) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    try:
        _write(tmp, state, pipeline_toml)
        os.replace(tmp, path)
    except BaseException:  # an interrupt or a full disk: the old checkpoint stays as it was
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def _write(tmp: Path, state: State, pipeline_toml: str) -> None:
    with h5py.File(tmp, "w") as f:
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["ndim"] = state.ndim
        f.attrs["real"] = state.real.name
        f.attrs["n"] = state.n
        f.attrs["pipeline"] = pipeline_toml
        g = f.create_group("fields")
        for name, arr in state.fields.items():
            g.create_dataset(name, data=arr)
        s = f.create_group("scalars")
        for name, value in state.scalars.items():
            if isinstance(value, (bool, np.bool_)):
                s.attrs[name] = np.bool_(value)
            elif isinstance(value, (int, float, np.integer, np.floating)):
                s.attrs[name] = value
        b = f.create_group("box")
        b.create_dataset("lo", data=state.box.lo)
        b.create_dataset("hi", data=state.box.hi)
        b.create_dataset("periodic", data=state.box.periodic)
        f.flush()


def stale_temporaries(folder) -> list[Path]:
    """Temporary files of checkpoint writes a killed process left in ``folder``."""
    return sorted(p for p in Path(folder).glob("*.h5.*.tmp") if p.is_file())


def checkpoint_position(path) -> tuple[int, float]:
    """(step, t) of a checkpoint, reading only its scalars."""
    with h5py.File(path, "r") as f:
        s = f["scalars"].attrs
        return int(s.get("step", 0)), float(s.get("t", 0.0))


def load_checkpoint(path) -> tuple[State, str]:
    """Return the saved state and the resolved pipeline TOML."""
    with h5py.File(path, "r") as f:
        version = int(f.attrs.get("format_version", 0))
        if version != FORMAT_VERSION:
            raise ValueError(f"{path}: checkpoint format {version}, expected {FORMAT_VERSION}")
        box = Box(np.array(f["box/lo"]), np.array(f["box/hi"]), np.array(f["box/periodic"]))
        state = State(ndim=int(f.attrs["ndim"]), real=np.dtype(str(f.attrs["real"])), box=box)
        state.n = int(f.attrs["n"])
        for name, ds in f["fields"].items():
            state.fields[name] = np.ascontiguousarray(ds[()])
        # checkpoints written before particles had a kind: all fluid
        state.fields.setdefault("kind", np.zeros(state.n, dtype=np.int32))
        for name, value in f["scalars"].attrs.items():
            if isinstance(value, np.bool_):
                value = bool(value)
            elif isinstance(value, np.integer):
                value = int(value)
            elif isinstance(value, np.floating):
                value = float(value)
            state.scalars[name] = value
        text = str(f.attrs["pipeline"])
    return state, text

"""Tests of pipesph.io.appending, what the NetCDF and VTKHDF writers share: the check of the
folder a new file goes into, how many records a resume keeps, and the file object's
behaviour (len, closed, an idempotent close, repr, fsync) through both writers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipesph.io.appending import check_parent_dir, records_kept
from pipesph.io.netcdf import ParticleWriter, SeriesWriter
from pipesph.io.vtkhdf import VtkHdfWriter

N = 4
SERIES = {"E": {"units": "J"}}
PARTICLES = {"rho": {"units": "kg m-3"}}
ARRAYS = {"rho": {"components": 1}}


def series(path, **kw):
    return SeriesWriter(path, SERIES, {}, **kw)


def particles(path, **kw):
    return ParticleWriter(path, N, PARTICLES, {}, **kw)


def vtkhdf(path, **kw):
    return VtkHdfWriter(path, N, ARRAYS, {}, capacity=2, **kw)


def append(writer, t):
    if isinstance(writer, VtkHdfWriter):
        writer.append(t, np.zeros((N, 2)), {"rho": np.full(N, t)})
    elif isinstance(writer, ParticleWriter):
        writer.append(t, {"rho": np.full(N, t)})
    else:
        writer.append(t, {"E": t})


WRITERS = [(series, "series.nc", "records"), (particles, "snap.nc", "records"),
           (vtkhdf, "particles.vtkhdf", "steps")]


@pytest.mark.parametrize("times, after, kept", [
    ([0.0, 1.0, 2.0], None, 3),
    ([0.0, 1.0, 2.0], 1.0, 2),          # a record at the restart time stays
    ([0.0, 1.0, 2.0], 1.5, 2),
    ([0.0, 1.0, 2.0], 5.0, 3),
    ([0.0, 1.0, 2.0], -1.0, 0),
    ([0.0, math.nan, 2.0], 5.0, 1),     # a NaN time counts as later
    ([], 1.0, 0),
])
def test_records_kept(times, after, kept):
    assert records_kept(times, after) == kept


@pytest.mark.parametrize("make, name, _", WRITERS)
def test_a_missing_folder_or_a_file_as_folder_is_refused_naming_the_file(tmp_path, make, name, _):
    with pytest.raises(FileNotFoundError, match="does not exist") as info:
        make(tmp_path / "nowhere" / name)
    assert name in str(info.value)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(NotADirectoryError, match="is not a directory") as info:
        make(blocker / name)
    assert name in str(info.value)


def test_check_parent_dir_names_the_format(tmp_path):
    with pytest.raises(FileNotFoundError, match="cannot create VTKHDF file"):
        check_parent_dir(str(tmp_path / "no" / "x.vtkhdf"), "VTKHDF")
    check_parent_dir(str(tmp_path / "x.nc"), "NetCDF")   # a writable folder: no error


@pytest.mark.parametrize("fsync", [False, True])
@pytest.mark.parametrize("make, name, unit", WRITERS)
def test_length_closed_close_and_repr(tmp_path, make, name, unit, fsync):
    path = tmp_path / name
    writer = make(path, fsync=fsync)
    for t in (0.0, 0.5, 1.0):
        append(writer, t)
    assert len(writer) == 3 and not writer.closed and writer.path == str(path)
    assert repr(writer) == f"{type(writer).__name__}({str(path)!r}, 3 {unit})"
    writer.close()
    writer.close()                       # idempotent
    assert writer.closed and repr(writer).endswith(", closed)")
    with pytest.raises(ValueError, match="is closed"):
        append(writer, 2.0)
    with type(writer).open_existing(path, after_time=0.5, fsync=fsync) as again:
        assert len(again) == 2           # the record after the restart time is dropped
        append(again, 0.75)
        assert len(again) == 3
    assert again.closed

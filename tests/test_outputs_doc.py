"""docs/outputs.md's tables are the attributes a run writes: every variable of a cavity run's
series.nc and particles.nc is in them with its units and long_name, and every row names a
variable the run writes (rows marked 3-D or MPI only excepted)."""
from __future__ import annotations

import re

import pytest
from conftest import ROOT, load_nc

from pipesph.api import run

DOC = ROOT / "docs" / "outputs.md"
ROW = re.compile(r"^\| `(\w+)` \| ([^|]*) \| (.*) \|$")
ONLY = re.compile(r"^MPI runs only: | \(3-D runs only\)$")


def _tables() -> dict[str, dict[str, tuple[str, str]]]:
    """{"particles.nc": {name: (units, long_name)}, "series.nc": {...}}, from the doc."""
    tables, current = {}, None
    for line in DOC.read_text().splitlines():
        if line.startswith("## "):
            current = tables.setdefault(line[3:].strip(), {})
        elif current is not None and (row := ROW.match(line)):
            current[row.group(1)] = (row.group(2).strip(), row.group(3).strip())
    return tables


@pytest.fixture(scope="module")
def cavity(tmp_path_factory):
    out = tmp_path_factory.mktemp("cavity")
    run("pipesph_walls:lid_driven_cavity_heun.toml", {"nx": 10, "steps": 2, "output_every": 1},
        out_dir=out / "run")
    return out / "run"


@pytest.mark.parametrize("name", ["particles.nc", "series.nc"])
def test_the_outputs_tables_are_what_a_run_writes(cavity, name):
    documented = _tables()[name]
    ds = load_nc(cavity / name)
    written = {v: (ds[v].attrs.get("units", ""), ds[v].attrs.get("long_name", ""))
               for v in ds.variables if v != "time"}
    missing = sorted(set(written) - set(documented))
    assert not missing, f"{name}: written but not in docs/outputs.md: {missing}"
    for var, (units, long_name) in written.items():
        assert documented[var] == (units, long_name), (name, var, documented[var])
    for var, (_units, long_name) in documented.items():
        assert var in written or ONLY.search(long_name), \
            f"{name}: docs/outputs.md documents {var!r}, which the run does not write"

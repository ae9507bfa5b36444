"""The sweep package's imports (no cycle through pipesph.cli or pipesph.report), and each
point's own run status (run.json) in its summary and in sweep.nc. Nothing runs here: the
run folders are fakes."""
from __future__ import annotations

import ast
from pathlib import Path

from pipesph.sweep import read_sweep

ROOT = Path(__file__).resolve().parents[1]
SWEEP = """
[sweep]
pipeline = "pipesph:euler.toml"
[axes]
courant = [0.1, 0.2, 0.3, 0.5]
"""


def _imported(path: Path) -> set[str]:
    """Absolute names of the pipesph modules a file imports (anywhere in it)."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[:len(package.split(".")) - node.level + 1] \
                if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            found.add(module)
            found.update(f"{module}.{a.name}" for a in node.names)
    return found


def test_the_sweep_package_imports_neither_the_cli_nor_the_run_report():
    """pipesph.cli and pipesph.report import the sweep package: it must not import them."""
    for path in sorted((ROOT / "pipesph" / "sweep").glob("*.py")):
        names = _imported(path)
        assert not names & {"pipesph.cli", "pipesph.report"}, (path.name, sorted(names))


# --- run status ------------------------------------------------------------------------------

def _folders(tmp_path) -> dict:
    from test_report_figures import fake_run  # fake run folders: no simulation

    return {"finished": fake_run(tmp_path / "f"),
            "interrupted": fake_run(tmp_path / "i", status="interrupted", t_json=0.006),
            "none": fake_run(tmp_path / "n", status=None)}


def test_summary_and_sweep_nc_carry_the_runs_own_status(write, tmp_path):
    from pipesph.sweep.results import build_dataset
    from pipesph.sweep.summary import summarize

    summaries = {k: summarize(f, 1.0) for k, f in _folders(tmp_path).items()}
    assert {k: s["run_status"] for k, s in summaries.items()} == \
        {"finished": "finished", "interrupted": "interrupted", "none": "none"}
    assert summaries["finished"]["steps"] == 8   # the numbers are still there

    sweep = read_sweep(write("s.toml", SWEEP))
    names = [p.name for p in sweep.points]
    records = {names[0]: {"status": "ok", "summary": summaries["finished"]},
               names[1]: {"status": "failed", "message": "stopped by SIGTERM",
                          "summary": summaries["interrupted"]},
               names[2]: {"status": "running"}}   # killed mid-run: no summary yet
    ds = build_dataset(sweep, records)
    assert list(ds["run_status"].values) == ["finished", "interrupted", "running", "none"]
    assert list(ds["status"].values) == ["ok", "failed", "pending", "pending"]
    assert "killed" in ds["run_status"].attrs["long_name"]

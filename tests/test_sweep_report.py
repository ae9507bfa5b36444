"""The sweep figures (``pipesph report SWEEP_DIR``), asserted on matplotlib objects: a
two-value axis on a log scale with its ticks at its values and a label saying so, points
that did not finish marked with a legend entry, pending ones counted in the title. sweep.nc
is built from fake status records: nothing runs."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipesph.sweep import read_sweep
from pipesph.sweep.results import build_dataset, write_dataset

pytest.importorskip("matplotlib")

SWEEP = """
[sweep]
pipeline = "pipesph:euler.toml"
[set]
nx = 12
[axes]
pipeline = ["pipesph:euler.toml", "pipesph:heun.toml"]
courant = [0.1, 0.5]
"""
NAN = float("nan")


def _summary(drift, evals=40.0):
    return {"max_abs_dE_total_star": drift, "max_R_dt_star": drift / 2,
            "max_R_gradgamma_star": drift / 3, "evals_per_unit_time": evals,
            "run_status": "finished"}


@pytest.fixture
def figures(monkeypatch):
    import matplotlib.pyplot as plt

    from pipesph.sweep import report

    seen = {}

    def keep(fig, path):
        fig.canvas.draw()
        seen[Path(path).name.split("_", 1)[1]] = fig
        return Path(path)

    monkeypatch.setattr(report, "_save", keep)
    yield seen
    for fig in seen.values():
        plt.close(fig)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep_report") / "s.toml"
    path.write_text(SWEEP)
    return read_sweep(path)


def _folder(tmp_path, sweep, statuses: dict) -> Path:
    """A sweep folder whose sweep.nc holds ``statuses`` ({point: (status, summary)})."""
    records = {name: {"status": status, "message": "", "summary": summary}
               for name, (status, summary) in statuses.items()}
    folder = tmp_path / "sw"
    folder.mkdir()
    write_dataset(build_dataset(sweep, records), folder)
    return folder


def test_unfinished_points_are_marked_and_pending_ones_counted(sweep, tmp_path, figures):
    from pipesph.sweep.report import make_sweep_report

    folder = _folder(tmp_path, sweep, {
        "pipeline=euler,courant=0.1": ("ok", _summary(1e-4, 80.0)),
        "pipeline=euler,courant=0.5": ("diverged", {**_summary(3e-2, 20.0),
                                                    "run_status": "diverged"}),
        "pipeline=heun,courant=0.1": ("failed", {**_summary(NAN, NAN),
                                                 "run_status": "interrupted"}),
    })   # heun Co = 0.5: pending
    make_sweep_report(folder, tmp_path / "figs")
    fig = figures["drift_vs_courant.png"]
    ax = fig.axes[0]
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts == ["euler", "heun", "diverged (at the value it reached)",
                     "failed or interrupted (at the value it reached)"], texts
    marks = [(line.get_marker(), line.get_markerfacecolor() == "none",
              list(line.get_xdata()), list(line.get_ydata()))
             for line in ax.get_lines() if line.get_linestyle() == "None"]
    assert ("x", False, [0.5], [3e-2]) in marks    # diverged, at the value it reached
    assert ("s", True, [0.1], [0.96]) in marks     # failed without a value: at the top edge
    assert "not drawn: 1 pending of 4 points" in fig._suptitle.get_text()


def test_a_two_value_axis_on_a_log_scale_has_ticks_at_its_values(sweep, tmp_path, figures):
    from pipesph.sweep.report import make_sweep_report

    folder = _folder(tmp_path, sweep, {
        p.name: ("ok", _summary(drift, evals))
        for p, drift, evals in zip(sweep.points, (1e-4, 1e-2, 1e-5, 2e-3), (80, 20, 160, 40))})
    make_sweep_report(folder, tmp_path / "figs")
    for ax in figures["drift_vs_courant.png"].axes:
        assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
        assert ax.get_xlabel() == "Courant number Co = c0 dt / dx (log scale) [-]"
        assert "(log scale)" in ax.get_ylabel()
        np.testing.assert_allclose(ax.get_xticks(), [0.1, 0.5])
        assert [t.get_text() for t in ax.get_xticklabels()] == ["0.1", "0.5"]
        assert [line.get_label() for line in ax.get_lines()] == ["euler", "heun"]
    cost = figures["cost_vs_error.png"].axes[0]
    assert cost.get_xscale() == "log" and "(log scale)" in cost.get_xlabel()
    shown = [t.get_text() for t in cost.get_xticklabels() if t.get_text()]
    assert len(shown) >= 2, shown   # 20 to 160: a reader sees at least two values
    assert "not drawn" not in figures["cost_vs_error.png"]._suptitle.get_text()

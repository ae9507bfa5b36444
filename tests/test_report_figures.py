"""``pipesph report`` figures, asserted on matplotlib objects: log axes say so in their
label, a snapshot strip shares one colour range (and one colour bar) per quantity, and runs
that did not finish are dashed and labelled where they stopped. The run folders are fakes
(run.json, series.nc, particles.nc, pipeline.resolved.toml written here): no simulation."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

pytest.importorskip("matplotlib")

C0, L = 100.0, 1.0   # jets: t c0 / L = 100 t


def fake_run(folder: Path, status: str | None = "finished", t_json: float | None = None,
             t_last: float = 0.01, records: int = 9, overrides: dict | None = None) -> Path:
    """A run folder as a jets run leaves it: series to ``t_last``, run.json with ``status``
    and ``t_json`` (none when status is None), four snapshots."""
    folder.mkdir(parents=True)
    t = np.linspace(0.0, t_last, records)
    rising = np.linspace(0.0, 1.0, records) ** 2
    series = {"dE_total_star": 1e-4 * rising * 300, "dE_k_star": -0.4 * rising,
              "R_dt_star": 1e-5 + 1e-2 * rising, "R_gradgamma_star": 1e-4 + 1e-1 * rising,
              "min_pair_distance": 1.0 - 0.2 * rising, "E_k": 1.0 - 0.4 * rising,
              "dt": np.full(records, t_last / (records - 1)), "step": np.arange(records),
              "n_evals": np.ones(records)}
    xr.Dataset({k: ("time", v, {"units": "1"}) for k, v in series.items()},
               coords={"time": ("time", t, {"units": "s"})}).to_netcdf(folder / "series.nc")
    rng = np.random.default_rng(0)
    snaps = np.linspace(0.0, t_last, 4)
    shape = (len(snaps), 16)
    grid = np.meshgrid(np.linspace(-0.9, 0.9, 4), np.linspace(-0.9, 0.9, 4))
    particles = {
        "x": (np.broadcast_to(grid[0].ravel(), shape), "m"),
        "y": (np.broadcast_to(grid[1].ravel(), shape), "m"),
        # the pressure grows snapshot by snapshot: per-panel ranges would differ
        "p": (np.arange(1, 5)[:, None] * 50.0 * rng.random(shape), "Pa"),
        "e_gradgamma": (rng.normal(0.0, 1.0, shape) * np.arange(4)[:, None], "J kg-1"),
    }
    xr.Dataset({k: (("time", "particle"), np.array(v), {"units": u})
                for k, (v, u) in particles.items()},
               coords={"time": ("time", snaps, {"units": "s"})}).to_netcdf(
        folder / "particles.nc")
    sets = "".join(f"{k} = {v!r}\n" for k, v in (overrides or {}).items())
    (folder / "pipeline.resolved.toml").write_text(
        f'[pipeline]\nname = "euler"\n[parameters]\nc0 = {C0}\nL = {L}\n'
        f'[provenance.overrides]\n{sets}[[blocks.case]]\nid = "case"\ntool = "case.jets"\n')
    if status is not None:
        (folder / "run.json").write_text(json.dumps(
            {"format": 1, "status": status, "t": t_json if t_json is not None else t_last,
             "t_end": 0.01}))
    return folder


@pytest.fixture
def figures(monkeypatch):
    """{file name: figure} of what the report saves (closed after the test)."""
    import matplotlib.pyplot as plt

    from pipesph import report

    seen = {}

    def keep(fig, path, tight=True):
        fig.canvas.draw()   # ticks and colour bars as they would be saved
        seen[Path(path).name] = fig
        return Path(path)

    monkeypatch.setattr(report, "_save", keep)
    yield seen
    for fig in seen.values():
        plt.close(fig)


def _plots(fig):
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def test_log_axes_say_so_in_their_label(tmp_path, figures):
    from pipesph.report import make_report

    make_report([fake_run(tmp_path / "a")], tmp_path / "figs")
    checked = 0
    for name in ("energy.png", "residuals.png", "spacing.png"):
        for ax in _plots(figures[name]):
            for scale, text in ((ax.get_xscale(), ax.get_xlabel()),
                                (ax.get_yscale(), ax.get_ylabel())):
                assert ("(log scale)" in text) == (scale == "log"), (name, scale, text)
                assert text.endswith("]"), text   # the unit stays last
                checked += scale == "log"
    assert checked == 3   # |dE*|, R_Dt*, R_gradgamma*
    energy = _plots(figures["energy.png"])
    assert energy[1].get_ylabel() == "|E - E(0)| / E_k(0) (log scale) [-]"


def test_snapshot_strip_shares_one_colour_range_per_quantity(tmp_path, figures):
    from pipesph.report import make_report

    make_report([fake_run(tmp_path / "a")], tmp_path / "figs")
    fig = figures["snapshot_a.png"]
    panels = _plots(fig)
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(panels) == 8 and len(bars) == 2   # p and e_gradgamma, four snapshots each
    for row, bar in zip((panels[:4], panels[4:]), bars):
        clims = {ax.collections[0].get_clim() for ax in row}
        assert len(clims) == 1, clims
        (vmin, vmax), = clims
        assert vmin < vmax
        # the bar shows that very range
        assert bar.get_ylim() == pytest.approx((vmin, vmax))
    pressures = [ax.collections[0].get_array() for ax in panels[:4]]
    assert max(p.max() for p in pressures) > 3 * pressures[0].max()   # a range for all four


@pytest.mark.parametrize("status, t_json, note", [
    ("interrupted", 0.006, "(interrupted at t c0 / L = 0.6)"),
    ("diverged", 0.004, "(diverged at t c0 / L = 0.4)"),
    ("failed", 0.003, "(failed at t c0 / L = 0.3)"),
    ("running", 0.0, "(running or killed at t c0 / L = 0.7)"),   # its t is the start's
])
def test_unfinished_runs_are_dashed_and_say_where_they_stopped(tmp_path, figures, status,
                                                              t_json, note):
    from pipesph.report import make_report

    done = fake_run(tmp_path / "done", overrides={"courant": 0.1})
    cut = fake_run(tmp_path / "cut", status=status, t_json=t_json, t_last=0.007,
                   overrides={"courant": 0.5})
    make_report([done, cut], tmp_path / "figs")
    for name in ("energy.png", "residuals.png", "spacing.png"):
        ax = _plots(figures[name])[0]
        texts = [t.get_text() for t in ax.get_legend().get_texts()]
        assert texts == ["euler, Co = 0.1", f"euler, Co = 0.5 {note}"], (name, texts)
        styles = {line.get_label(): line.get_linestyle() for line in ax.get_lines()}
        assert styles["euler, Co = 0.1"] == "-" and styles[texts[1]] == "--", styles
    title = figures["snapshot_cut.png"]._suptitle.get_text()
    assert note in title
    assert "(" not in figures["snapshot_done.png"]._suptitle.get_text().split("(run")[0]


def test_a_run_without_run_json_is_drawn_as_finished(tmp_path, figures):
    from pipesph.report import make_report

    make_report([fake_run(tmp_path / "old", status=None)], tmp_path / "figs")
    (line,) = _plots(figures["energy.png"])[0].get_lines()[:1]
    assert line.get_linestyle() == "-" and line.get_label() == "euler"


def test_a_setting_left_at_its_default_is_named_beside_runs_that_set_it(tmp_path, figures):
    """Comparing an nx sweep where one run kept the pipeline's nx: its label says the nx it
    ran with (from the resolved parameters) instead of looking like a different pipeline."""
    from pipesph.report import make_report

    coarse = fake_run(tmp_path / "coarse", overrides={"nx": 24})
    default = fake_run(tmp_path / "default")
    text = (default / "pipeline.resolved.toml").read_text()
    (default / "pipeline.resolved.toml").write_text(text.replace("[parameters]\n",
                                                                 "[parameters]\nnx = 32\n"))
    make_report([coarse, default], tmp_path / "figs")
    ax = _plots(figures["energy.png"])[0]
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts == ["euler, nx = 24", "euler, nx = 32"], texts

"""Walls with prescribed motion (walls.motion, pipesph_walls:piston.toml): every stage of
every scheme sees the walls where they are at the stage's time, the run ends with them at
d(t_end), the books close with the piston's work, and bad input is refused."""
from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from pipesph_walls.booking import booked_energy_change
from pipesph_walls.motion import WallMotion

from pipesph.api import run
from pipesph.engine.errors import PipelineError

PISTON = "pipesph_walls:piston.toml"
TINY = {"nx": 20, "output_every": 100}  # dx = 0.1 m


def _pipeline(tmp_path, scheme: str):
    path = tmp_path / f"tank_{scheme}.toml"
    path.write_text('[pipeline]\nextend = ["pipesph_walls:cases/hydrostatic_tank.toml", '
                    f'"pipesph:schemes/{scheme}.toml"]\n')
    return path


@pytest.mark.slow
@pytest.mark.tool("walls.motion")
@pytest.mark.parametrize("scheme, offsets", [
    ("heun", [1.0, 0.5, 1.0]),            # predictor, the analysis' t*, then the update
    ("rk4", [0.5, 0.5, 1.0, 1.0, 0.5]),   # stages 1-3 (stage 4 does not move), update, t*
    ("euler", [1.0, 0.5]),
])
def test_every_stage_sees_the_walls_at_its_own_time(tmp_path, monkeypatch, scheme, offsets):
    """The executor puts the moving walls at t_n + stage_offset dt after every tool that
    moves the state; recorded per step, the offsets are the scheme's stage times."""
    seen = []
    original = WallMotion.apply

    def recording(self, state, t):
        seen.append((float(state.scalars["t"]), float(state.scalars["dt"]), t))
        original(self, state, t)

    monkeypatch.setattr(WallMotion, "apply", recording)
    run(_pipeline(tmp_path, scheme), {**TINY, "steps": 2}, out_dir=tmp_path / "out",
        modifiers=[PISTON])
    per_step = len(seen) // 2
    assert len(seen) == 2 * per_step
    steps = [seen[:per_step], seen[per_step:]]
    dt = seen[0][1]
    for k, records in enumerate(steps):
        t_n = k * dt
        got = sorted(round((t - t_n) / dt, 12) for _t, _dt, t in records)
        assert got == sorted(offsets), (scheme, k, records)


@pytest.mark.slow
@pytest.mark.tool("walls.motion")
def test_the_midpoint_iterations_see_the_walls_at_the_half_step(tmp_path, monkeypatch):
    seen = []
    original = WallMotion.apply

    def recording(self, state, t):
        seen.append(t)
        original(self, state, t)

    monkeypatch.setattr(WallMotion, "apply", recording)
    res = run(_pipeline(tmp_path, "midpoint"), {**TINY, "steps": 1}, out_dir=tmp_path / "out",
              modifiers=[PISTON])
    dt = float(res.state.scalars["dt"])
    offsets = np.round(np.array(seen) / dt, 12)
    assert set(offsets) == {0.5, 1.0}
    assert np.count_nonzero(offsets == 1.0) == 1  # the update; every inner stage at t + dt/2
    assert np.count_nonzero(offsets == 0.5) >= 3


@pytest.mark.slow
@pytest.mark.tool("walls.motion")
def test_the_piston_pushes_the_water_and_the_books_close(tmp_path):
    """Heun, the piston's stroke out and back: at the end the moving rows sit at
    motion_ref + d(t_end) with u = v(t_end) exactly, fixed walls never moved, the piston did
    work on the fluid (P_wall_ext > 0 while pushing) and E_total changed by the integral of
    the booked powers (P_wall carries the piston's pressure work)."""
    out = tmp_path / "out"
    res = run("pipesph_walls:hydrostatic_tank_heun.toml", {**TINY, "t_end": 0.3},
              out_dir=out, modifiers=[PISTON])
    st = res.state
    f = st.fields
    t = float(st.scalars["t"])
    moving = f["moving"] > 0
    assert moving.sum() > 10
    d = 0.02 * (1 - np.cos(2 * np.pi * t))
    np.testing.assert_allclose(f["r"][moving], f["motion_ref"][moving] + [d, 0.0], rtol=0,
                               atol=1e-15)
    np.testing.assert_allclose(f["u"][moving, 0], 0.04 * np.pi * np.sin(2 * np.pi * t),
                               rtol=1e-14)
    assert d > 0.01
    with xr.open_dataset(out / "particles.nc") as ds:
        fixed = (ds["kind"].values != 0)
        x0 = ds["x"].values[0]
        still = fixed & (x0 > 0.0)  # the floor and the right wall
        np.testing.assert_array_equal(ds["x"].values[-1][still], x0[still])
    with xr.open_dataset(out / "series.nc") as s:
        assert float(s["P_wall_ext"][1:].max()) > 0
        assert float(s["E_k"][-1]) > 1e-3
        drift, booked = booked_energy_change(s, "balance_error_walls")
        np.testing.assert_allclose(drift, booked, rtol=0,
                                   atol=1e-9 * float(s["E_total"][0]))


def test_a_velocity_that_is_not_the_displacements_derivative_is_refused(tmp_path):
    with pytest.raises(PipelineError) as err:
        run("pipesph_walls:hydrostatic_tank_heun.toml",
            {**TINY, "steps": 1, "piston_velocity": ["0.05 * cos(2 * pi * t)", "0"]},
            out_dir=tmp_path / "out", modifiers=[PISTON])
    text = str(err.value)
    assert "piston.toml" in text and "'velocity'" in text and "time derivative" in text


def test_a_region_without_walls_and_a_wrong_axis_count_are_refused(tmp_path):
    with pytest.raises(PipelineError, match="expected 2 expressions"):
        run("pipesph_walls:hydrostatic_tank_heun.toml",
            {**TINY, "steps": 1, "piston_displacement": ["0"], "piston_velocity": ["0"]},
            out_dir=tmp_path / "a", modifiers=[PISTON])
    with pytest.raises(PipelineError, match="no wall particle inside") as err:  # exit 2
        run("pipesph_walls:hydrostatic_tank_heun.toml",
            {**TINY, "steps": 1, "piston_region_lo": [50.0, 50.0],
             "piston_region_hi": [60.0, 60.0]}, out_dir=tmp_path / "b", modifiers=[PISTON])
    assert "tool 'setup.piston'" in str(err.value) and "region_lo" in str(err.value)
    with pytest.raises(PipelineError, match="expected region_lo <= region_hi"):  # before a step
        run("pipesph_walls:hydrostatic_tank_heun.toml",
            {**TINY, "steps": 1, "piston_region_lo": [5.0, 5.0],
             "piston_region_hi": [1.0, 6.0]}, out_dir=tmp_path / "c", modifiers=[PISTON])
    assert not (tmp_path / "c").exists()  # refused by the checks: nothing created

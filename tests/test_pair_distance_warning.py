"""``diagnostic.min_pair_distance`` warns once, the first time the closest pair comes nearer
than ``warn_below`` dx (default 0.3), naming the time and step and the shifting modifier."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import xarray as xr
from conftest import PIPELINES

from pipesph.api import run
from pipesph.testing import context, make_state, make_tool, run_tool
from pipesph.tools.diagnostics import ClumpingWarning

pytestmark = pytest.mark.tool("diagnostic.min_pair_distance")


def clumping_warnings(caught) -> list[str]:
    return [str(w.message) for w in caught if issubclass(w.category, ClumpingWarning)]


def diagnose(r_mins, **params) -> list[str]:
    """Run the tool once per value of the closest distance [m] (dx = 1 m, step k at t = k s);
    the clumping warnings it gave."""
    ctx = context()
    tool = make_tool("diagnostic.min_pair_distance", ctx, **params)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k, r in enumerate(r_mins):
            st = make_state(2, r=np.zeros((2, 2)), r_min=np.array([r, 2.0]),
                            scalars={"dx": 1.0, "t": float(k), "step": k})
            run_tool(tool, st, ctx)
            assert st.scalars["min_pair_distance"] == r
    return clumping_warnings(caught)


def test_the_first_drop_below_the_threshold_warns_once_naming_time_step_and_shifting():
    found = diagnose([1.0, 0.5, 0.29, 0.1, 0.4, 0.2])
    assert len(found) == 1
    assert "0.29 dx" in found[0] and "t = 2 s (step 2)" in found[0]
    assert "--with pipesph_shifting:shifting.toml" in found[0]


def test_the_threshold_is_a_parameter_and_zero_turns_the_warning_off():
    assert len(diagnose([0.5, 0.45], warn_below=0.49)) == 1
    assert diagnose([0.5, 0.01, 0.0], warn_below=0.0) == []
    assert diagnose([1.0, 0.3, 0.31]) == []  # not below 0.3


def run_warnings(tmp_path, pipeline: str, overrides: dict):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run(PIPELINES / pipeline, overrides, out_dir=tmp_path / "run")
    with xr.open_dataset(tmp_path / "run" / "series.nc") as ds:
        return clumping_warnings(caught), ds["min_pair_distance"].values, ds["step"].values


def test_a_run_whose_particles_clump_warns_exactly_once(tmp_path):
    """The jets with a slow speed of sound (c0 = 5 U): the impact pushes particles together."""
    found, distance, step = run_warnings(tmp_path, "euler.toml", {
        "nx": 12, "c0": 5.0, "t_end": 0.1, "analysis": False})
    below = np.flatnonzero(distance < 0.3)
    assert len(below) > 1  # below for several records, one warning
    assert len(found) == 1
    # measured at the start of the step that series.nc records at its end
    assert f"(step {step[below[0]] - 1})" in found[0]


def test_a_run_that_does_not_clump_does_not_warn(tmp_path):
    found, distance, _ = run_warnings(tmp_path, "heun.toml", {"nx": 12, "t_end": 0.004})
    assert distance.min() > 0.5 and found == []


def test_a_run_that_shifts_already_is_not_told_to_add_shifting(tmp_path):
    """The same clumping jets with the shifting modifier: the advice names the shift's
    strength and the time step instead of the modifier the run already has."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run(PIPELINES / "euler.toml", {"nx": 12, "c0": 5.0, "t_end": 0.1, "analysis": False,
                                       "shift_strength": 0.01},
            out_dir=tmp_path / "run", modifiers=["pipesph_shifting:shifting.toml"])
    found = clumping_warnings(caught)
    assert len(found) == 1
    assert "shifts particles already" in found[0] and "--with" not in found[0]

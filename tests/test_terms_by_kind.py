"""A pair term that is zero without some particle kind (``PairTerm.zero_without_kinds``) is
left out where the state has none of it, and nothing changes by a bit
(pipesph/tools/interactions.py)."""
from __future__ import annotations

import numpy as np
import pytest

from pipesph.api import run
from pipesph.engine.tool import walk

pytest.importorskip("pipesph_shifting")
from pipesph_shifting.plugin import ShiftingWallNormal  # noqa: E402

SHIFTING = ["pipesph_shifting:shifting.toml"]
JETS = {"nx": 16, "steps": 6, "output_every": 100}


def final_fields(result) -> dict:
    st = result.state
    order = np.argsort(st.fields["id"])
    return {k: np.asarray(v)[order] for k, v in st.fields.items()}


def groups_leaving_out(result, term_id: str) -> list[str]:
    return [t.id for t in walk(result.executor.pipeline.root)
            if any(tid.split(".")[-1] == term_id for tid in getattr(t, "_absent", ()))]


def test_without_walls_the_wall_normal_is_left_out_and_nothing_changes(tmp_path, monkeypatch):
    left_out = run("pipesph:heun.toml", JETS, out_dir=tmp_path / "out", modifiers=SHIFTING)
    assert groups_leaving_out(left_out, "shift_wall_normal"), "the term was evaluated"
    monkeypatch.setattr(ShiftingWallNormal, "zero_without_kinds", ())
    evaluated = run("pipesph:heun.toml", JETS, out_dir=tmp_path / "in", modifiers=SHIFTING)
    assert not groups_leaving_out(evaluated, "shift_wall_normal")
    a, b = final_fields(left_out), final_fields(evaluated)
    assert set(a) == set(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert np.all(a["shift_wall_normal"] == 0.0)
    assert np.abs(a["shift"]).max() > 0  # the particles did shift


def test_with_walls_the_wall_normal_is_evaluated(tmp_path):
    res = run("pipesph_walls:dam_break_heun.toml", {"nx": 8, "steps": 2, "output_every": 100},
              out_dir=tmp_path / "db", modifiers=SHIFTING)
    assert not groups_leaving_out(res, "shift_wall_normal")
    fluid = res.state.fields["kind"] == 0
    assert np.abs(res.state.fields["shift_wall_normal"][fluid]).max() > 0


def test_an_unknown_kind_is_refused_naming_the_term(monkeypatch):
    from pipesph.testing import context, make_tool

    monkeypatch.setattr(ShiftingWallNormal, "zero_without_kinds", ("wal",))
    ctx = context()
    term = make_tool("term.shifting_wall_normal", ctx, id="normal")
    with pytest.raises(ValueError, match="'normal'.*zero_without_kinds.*'wal'.*fluid"):
        make_tool("sph.interactions", ctx, body=[term], id="sums").validate()

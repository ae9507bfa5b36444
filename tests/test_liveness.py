"""Unused pair terms are skipped (pipesph.engine.liveness) and results do not change by a bit.

Two layers: the liveness analysis on small hand-built trees (what is dead, what a loop, a
scratch copy, a whole-state reader and a partial writer keep alive), and whole runs with
``[pipeline] skip_unused_terms`` true and false, compared bit for bit (series, snapshots,
checkpoint), for an explicit scheme with the shifting plugin, RK4, the midpoint and a
viscous periodic case on the each-pair-once loop.
"""
from __future__ import annotations

import pytest
from test_reliability import assert_same_run

from pipesph.api import run
from pipesph.engine.build import build_pipeline, skip_unused_terms
from pipesph.engine.liveness import dead_outputs
from pipesph.engine.loader import load_document
from pipesph.engine.tool import Block, Sequence, Tool, walk
from pipesph.engine.variables import Field, Scalar
from pipesph.tools.control import Iterate, TimeLoop
from pipesph.tools.scratch import OnCopy

A, B, C = (Field(n, units="1") for n in "abc")
FLAG = Scalar("flag", dtype="bool")


def tool(tid, reads=(), writes=(), overwrites=False, reads_all=False, observer=False):
    cls = type(f"T_{tid}", (Tool,), {"name": f"test.{tid}", "reads": tuple(reads),
                                      "writes": tuple(writes), "overwrites_outputs": overwrites,
                                      "reads_all": reads_all, "observer": observer})
    return cls(tid)


def group(tid):
    """A stand-in interaction group: writes a and b in full at every run."""
    return tool(tid, writes=(A, B), overwrites=True)


def block(cls, tid, body, **params):
    b = cls(tid, params)
    b.body = list(body)
    return b


def dead(root, tid):
    found = dead_outputs(root)
    return next(found[id(t)] for t in walk(root) if t.id == tid)


def test_an_output_written_again_before_any_read_is_dead():
    root = block(Sequence, "root", [group("g1"), tool("use_a", reads=(A,)), group("g2"),
                                    tool("use_ab", reads=(A, B))])
    assert dead(root, "g1") == {"b"}   # b is overwritten by g2 before anyone reads it
    assert dead(root, "g2") == set()   # read after it


def test_every_name_is_live_at_the_end_of_the_pipeline():
    root = block(Sequence, "root", [group("g")])
    assert dead(root, "g") == set()


def test_a_whole_state_reader_keeps_everything_alive():
    root = block(Sequence, "root", [group("g1"), tool("writer", reads_all=True), group("g2")])
    assert dead(root, "g1") == set()


def test_a_write_that_may_be_partial_does_not_end_liveness():
    root = block(Sequence, "root", [group("g1"), tool("partial", writes=(B,)),
                                    tool("use_b", reads=(B,)), group("g2")])
    assert dead(root, "g1") == {"a"}  # b: what use_b reads may be partly g1's
    root = block(Sequence, "root", [group("g1"), group("g_full"), tool("use_b", reads=(B,)),
                                    group("g2")])
    assert dead(root, "g1") == {"a", "b"}  # ... unlike after a full overwrite


def test_in_a_loop_a_read_at_the_top_of_the_next_iteration_is_live():
    body = [tool("use_b", reads=(B,)), group("g"), tool("use_a", reads=(A,)),
            tool("stop", writes=(FLAG,))]
    root = block(Sequence, "root", [group("g0"), block(Iterate, "loop", body, count=3,
                                                       until="flag"), group("g_after")])
    assert dead(root, "g") == set()          # b is read by the next iteration
    assert dead(root, "g0") == {"a"}         # b is read by the first; a never before g
    body = [group("g"), tool("use_a", reads=(A,)), tool("stop", writes=(FLAG,))]
    root = block(Sequence, "root", [group("g0"), block(Iterate, "loop", body, count=3,
                                                       until="flag"), group("g_after")])
    assert dead(root, "g") == {"b"}
    assert dead(root, "g0") == {"a", "b"}    # the loop body writes both before reading


def test_a_loop_that_may_not_run_keeps_what_follows_it_alive():
    body = [group("g"), tool("stop", writes=(FLAG,))]
    root = block(Sequence, "root", [group("g0"), block(Iterate, "loop", body, count=3),
                                    tool("use_a", reads=(A,)), group("g_end")])
    assert dead(root, "g0") == {"b"}  # a: read after the loop (which may not overwrite it)


def test_a_time_loop_runs_its_observers_before_the_first_step():
    body = [group("g"), tool("observe_b", reads=(B,), observer=True),
            tool("advance", writes=(C,))]
    root = block(Sequence, "root", [group("g0"), block(TimeLoop, "time", body, steps=2),
                                    group("g_end")])
    assert dead(root, "g0") == {"a"}


def test_a_scratch_copy_keeps_only_its_kept_fields():
    body = [group("g_copy"), tool("use_a", reads=(A,))]
    copy = block(OnCopy, "analysis", body, keep=["b"])
    root = block(Sequence, "root", [group("g1"), copy, group("g2")])
    assert dead(root, "g_copy") == set()  # a read inside, b kept
    copy = block(OnCopy, "analysis", [group("g_copy")], keep=[])
    root = block(Sequence, "root", [copy, tool("use_ab", reads=(A, B))])
    assert dead(root, "g_copy") == {"a", "b"}  # the copy's writes die with it
    root = block(Sequence, "root", [group("g1"), block(OnCopy, "analysis", [group("g_copy")]),
                                    tool("use_ab", reads=(A, B))])
    assert dead(root, "g1") == set()  # ... and kill nothing of the live state


def test_a_kept_field_the_copy_overwrites_in_full_ends_the_live_value():
    copy = block(OnCopy, "analysis", [group("g_copy")], keep=["b"])
    root = block(Sequence, "root", [group("g1"), tool("use_a", reads=(A,)), copy,
                                    tool("use_ab", reads=(A, B))])
    assert dead(root, "g1") == {"b"}      # the copy's b replaces g1's before anyone reads it
    assert dead(root, "g_copy") == {"a"}  # a dies with the copy
    # a loop in the copy may not run: the kept field may be the live one passed through
    loop = block(Iterate, "inner", [group("g_loop")], count=2, until="flag")
    copy = block(OnCopy, "analysis", [tool("set_flag", writes=(FLAG,)), loop], keep=["b"])
    root = block(Sequence, "root", [group("g1"), tool("use_a", reads=(A,)), copy,
                                    tool("use_ab", reads=(A, B))])
    assert dead(root, "g1") == set()


def test_a_tool_in_the_copy_can_declare_fields_the_copy_hands_back():
    """``keeps_from_copy`` (walls.balance's wall powers) acts as ``keep`` does: the live
    earlier value dies, and the copy's block hands the field back."""
    booker = tool("book_b", reads=(B,))
    booker.keeps_from_copy = (B,)
    copy = block(OnCopy, "analysis", [group("g_copy"), booker], keep=["a"])
    assert copy.kept_fields() == ("a", "b")
    root = block(Sequence, "root", [group("g1"), copy, tool("use_ab", reads=(A, B))])
    assert dead(root, "g1") == {"a", "b"}  # both replaced by the copy's before any read
    assert dead(root, "g_copy") == set()


def test_a_check_that_reads_the_whole_state_only_when_it_stops_reads_what_it_declares():
    check = tool("check", reads=(A,), reads_all=True)
    root = block(Sequence, "root", [group("g1"), check, group("g2"), tool("use_b", reads=(B,))])
    assert dead(root, "g1") == set()  # a whole-state reader keeps everything
    type(check).reads_all_on_failure_only = True
    assert dead(root, "g1") == {"b"}


# --- whole runs: skipping changes nothing --------------------------------------------------

SHIFTING = "pipesph_shifting:shifting.toml"
CASES = {
    "heun_shifting": ("pipesph:heun.toml", {"nx": 16, "t_end": 8 * 0.5 * (2 / 16) / 100},
                      [SHIFTING]),
    "rk4": ("pipesph:rk4.toml", {"nx": 16, "t_end": 6 * 0.5 * (2 / 16) / 100}, []),
    "midpoint": ("pipesph:implicit_midpoint.toml",
                 {"nx": 16, "t_end": 4 * 0.5 * (2 / 16) / 100, "iterations": 4}, [SHIFTING]),
    "tgv_heun": ("pipesph:tgv_heun.toml", {"nx": 20, "t_end": 0.02}, []),
    # walls: the wall powers come from the analysis copy, the scheme's evaluations skip them
    "dam_break_walls": ("pipesph_walls:dam_break_heun.toml", {"nx": 8, "steps": 6}, []),
}


def skipped(pipeline: str, over: dict, mods) -> dict:
    pl = build_pipeline(load_document(pipeline, over, mods))
    return {t.id: t.skipped_terms() for t in walk(pl.root)
            if getattr(t, "skipped_terms", None) and t.skipped_terms()}


@pytest.mark.parametrize("case", sorted(CASES))
def test_skipping_unused_terms_changes_no_result_by_a_bit(case, tmp_path):
    pipeline, over, mods = CASES[case]
    pytest.importorskip(mods[0].split(":")[0]) if mods else None
    assert skipped(pipeline, over, mods), "nothing is skipped: the test would prove nothing"
    plain = tmp_path / "every_term.toml"
    plain.write_text(f'[pipeline]\nname = "every_term"\nextend = "{pipeline}"\n'
                     "skip_unused_terms = false\n")
    assert not skipped(str(plain), over, mods)
    over = {**over, "output_every": 2}
    run(pipeline, over, out_dir=tmp_path / "skip", modifiers=mods)
    run(str(plain), over, out_dir=tmp_path / "all", modifiers=mods)
    assert_same_run(tmp_path / "skip", tmp_path / "all")


def test_the_evaluations_that_skip_are_the_ones_overwritten_or_on_the_copy():
    found = skipped("pipesph:heun.toml", {}, [])
    assert sorted(found) == ["time.analysis.at_midpoint.eval_mid.sums",
                             "time.integrate.eval_n.sums"]
    assert all(ids == ("time.integrate.eval_n.sums.nearest",) or
               ids == ("time.analysis.at_midpoint.eval_mid.sums.nearest",)
               for ids in found.values())
    # the midpoint's inner evaluation is read after its loop: it keeps every term
    found = skipped("pipesph:implicit_midpoint.toml", {}, [])
    assert sorted(found) == ["time.analysis.at_midpoint.eval_mid.sums"]


def test_the_header_key_must_be_a_boolean(tmp_path):
    from pipesph.engine.errors import PipelineError

    bad = tmp_path / "bad.toml"
    bad.write_text('[pipeline]\nextend = "pipesph:heun.toml"\nskip_unused_terms = "yes"\n')
    with pytest.raises(PipelineError, match="skip_unused_terms.*expected true or false"):
        build_pipeline(load_document(str(bad), {}, []))


def test_skip_unused_terms_is_idempotent():
    pl = build_pipeline(load_document("pipesph:heun.toml", {}, []))
    assert skip_unused_terms(pl.root) == {
        tid: list(ids) for tid, ids in skipped("pipesph:heun.toml", {}, []).items()}
    assert isinstance(pl.root, Block)

"""Stages in the data flow: which state (t_n, a stage, t*, t_{n+1}) each value belongs to,
and the scheme protocol of a time step. Checked before the run.

Tools that move the particles' state declare it, ``moves_state = "stage"`` (a predictor or
an inner stage), ``"t*"`` (the analysis' extended midpoint) or ``"t_{n+1}"`` (the final
update, the analysis' restore). Walking one time step in execution order, every field a tool
writes gets the label of the state current at that point. A *reduction* (``reduction =
True``: energies, powers, balances) must read fields of ONE state: reading, say, ``p`` of
t_{n+1} with ``delta_rho`` of t* is an error naming both, unless the tool lists the field in
``other_states`` (the balance reads the step's start values and increments on purpose).

The scheme protocol (``docs/design.md``): in a time step that moves the state, a tool keeps
the start of the step (writes ``r_n, u_n, rho_n, rho_dev_n``) before anything moves; the
increments ``Dr_Dt, Du_Dt, Drho_Dt`` are written; then a tool moves the state to t_{n+1}
(``scheme.update``; the analysis' restore, ``restores_state = True``, does not count).
Fields written outside the time loop (the mass, ids) carry no label.
"""
from __future__ import annotations

from .errors import PipelineError
from .tool import Block, Tool, leaves, walk
from .variables import Field

START = ("r_n", "u_n", "rho_n", "rho_dev_n")
INCREMENTS = ("Dr_Dt", "Du_Dt", "Drho_Dt")
MOVED = ("r", "u", "rho", "rho_dev")


def _fail(tool, message, key=None):
    raise PipelineError(message, file=getattr(tool, "source", None), tool=tool.id, key=key)


def check_states(root: Block) -> None:
    for loop in walk(root):
        if isinstance(loop, Block) and loop.time_loop:
            steps = leaves(loop)
            if any(getattr(t, "moves_state", None) for t in steps):
                check_protocol(loop, steps)
            check_reductions(loop)


def check_protocol(loop: Block, steps: list[Tool]) -> None:
    """Start kept before the first move; increments written; then the move to t_{n+1}."""
    names = [{v.name for v in t.outputs()} for t in steps]
    first_move = next(k for k, t in enumerate(steps) if getattr(t, "moves_state", None))
    start = next((k for k, out in enumerate(names) if set(START) <= out), None)
    if start is None or start > first_move:
        _fail(loop, f"the time step moves the state ({steps[first_move].id!r}) before any tool "
                    f"keeps its start {', '.join(START)} (scheme protocol: begin the block "
                    "'step' with scheme.store_start)", key="body")
    final = next((k for k, t in enumerate(steps)
                  if getattr(t, "moves_state", None) == "t_{n+1}"
                  and not getattr(t, "restores_state", False)), None)
    if final is None:
        _fail(loop, "the time step never moves the state to t_{n+1} (scheme protocol: end the "
                    "block 'step' with scheme.update)", key="body")
    for tool in steps:
        if getattr(tool, "moves_state", None) and "wall" in (getattr(tool, "kinds", None) or ()):
            _fail(tool, "a tool of the time step that moves the state declares kinds with "
                        "'wall': the schemes never integrate wall particles (scheme "
                        "protocol); prescribed wall motion is a tool outside the scheme that "
                        "sets the walls' r and u as functions of time", key="kinds")
    for name in INCREMENTS:
        if not any(name in out for out in names[:final]):
            _fail(steps[final], f"moves the state to t_{{n+1}} before any tool writes the "
                                f"increment {name!r} (scheme protocol: a scheme produces "
                                f"{', '.join(INCREMENTS)} and then applies them)", key=name)


def check_reductions(loop: Block) -> None:
    """Walk one time step; a scratch block's body (``scratch = True``) moves only its copy,
    so the labels of the live state are back after it."""
    label: dict[str, tuple[str, str]] = {}  # field -> (state, tool that wrote it)
    current = ["t_n"]

    def visit(tool):
        if isinstance(tool, Block) and not tool.runs_as_leaf:
            saved = (current[0], dict(label)) if tool.scratch else None
            for child in tool.body:
                visit(child)
            if saved is not None:
                current[0] = saved[0]
                label.clear()
                label.update(saved[1])
            return
        if getattr(tool, "reduction", False):
            skip = set(getattr(tool, "other_states", ()))
            seen: dict[str, list[str]] = {}
            for var in tool.inputs():
                if isinstance(var, Field) and var.name in label and var.name not in skip:
                    seen.setdefault(label[var.name][0], []).append(var.name)
            if len(seen) > 1:
                parts = "; ".join(f"{', '.join(v)} of {k}" for k, v in seen.items())
                _fail(tool, f"combines fields of different states ({parts}): a reduction reads "
                            "one state (move it, or list the field in other_states if that is "
                            "meant)")
        moved = getattr(tool, "moves_state", None)
        if moved:
            current[0] = moved
        for var in tool.outputs():
            if isinstance(var, Field):
                label[var.name] = (current[0], tool.id)

    for child in loop.body:
        visit(child)

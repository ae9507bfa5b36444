"""The unit of work: a tool declares what it reads and writes, its parameters, and runs.

Three kinds:

* :class:`Tool` -- a leaf: ``run(access)`` does the work (numba kernels on plain arrays).
* :class:`Block` -- a tool with a body of child tools (sequences, loops, interaction groups).
* :class:`PairTerm` -- a per-neighbour-pair contribution, fused by an interaction group into a
  single numba neighbour loop together with the group's other terms.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

from .standard import resolve
from .tool_parameters import Param
from .variables import Field, Scalar

if TYPE_CHECKING:  # pragma: no cover
    from .state import Access, State


class Tool:
    """Base class of every tool.

    Subclasses set ``name`` (the registry name used in pipelines, ``"eos.linear"``), ``reads``
    and ``writes`` (tuples of standard variable names such as ``"rho"``, or :class:`Field` /
    :class:`Scalar` declarations of their own), declare parameters as :class:`Param` class
    attributes, and implement :meth:`run`.
    """

    name: ClassVar[str] = ""
    reads: ClassVar[tuple] = ()
    writes: ClassVar[tuple] = ()
    #: fields the tool adds into (``drho_dt += ...``): written earlier by another tool, they
    #: are modified in place; see :mod:`pipesph.engine.accumulate`
    accumulates: ClassVar[tuple] = ()
    #: set by tools that create the particle set (initial conditions / cases)
    creates_particles: ClassVar[bool] = False
    #: set by tools that may reorder every particle field (neighbour search)
    reorders_particles: ClassVar[bool] = False
    #: set by tools that move particles between processes (``parallel.decompose``,
    #: ``parallel.migrate``)
    redistributes_particles: ClassVar[bool] = False
    #: a tool whose scalars come from particle fields combines them across processes
    #: through ``access.comm`` (:mod:`pipesph.engine.comm`); a distributed run refuses such a
    #: tool that does not say so. A ``reads_all`` tool that says so runs on every rank with
    #: its own rows; one that does not (the writers) runs on rank 0 with the gathered state
    reduces_across_ranks: ClassVar[bool] = False
    #: scalars that count the tool's calls, not particles (the same on every rank)
    counters: ClassVar[tuple[str, ...]] = ()
    #: every output (less the accumulated ones) is written in full at each run, so an earlier
    #: value nobody read is dead (interaction groups; :mod:`pipesph.engine.liveness`)
    overwrites_outputs: ClassVar[bool] = False
    #: observers (energies, writers) also run once at the start of a time loop
    observer: ClassVar[bool] = False
    #: writers, checkpoints and safety checks read the whole state (``access.snapshot()``)
    reads_all: ClassVar[bool] = False
    #: a ``reads_all`` tool that reads the whole state only when it stops the run (a safety
    #: check saving the last good state): the liveness counts only its declared ``reads``
    reads_all_on_failure_only: ClassVar[bool] = False
    #: the state the tool moves r, u, rho to: "stage", "t*" or "t_{n+1}" (see
    #: :mod:`pipesph.engine.stages`); None for tools that do not move it
    moves_state: ClassVar[str | None] = None
    #: the time of the state a ``moves_state`` tool leaves, as t_n + stage_offset dt (t_n the
    #: step's start time): where walls with prescribed motion are put after it (None: they
    #: stay where they are)
    stage_offset: ClassVar[float | None] = None
    #: fields that a scratch copy (``state.on_copy``) running this tool hands back to the
    #: live state, beside the block's own ``keep`` (``walls.balance``: the per-particle wall
    #: powers it books, so the writers show what was booked and the integration's
    #: evaluations need not compute them: :mod:`pipesph.engine.liveness`)
    keeps_from_copy: ClassVar[tuple] = ()
    #: the tool keeps the start of the step (``scheme.store_start``): its time is t_n
    marks_step_start: ClassVar[bool] = False
    #: particle kinds a tool acts on (names of :data:`pipesph.engine.standard.KINDS`). None:
    #: not declared. A tool that moves the state acts on fluid only unless it declares
    #: "wall" (prescribed wall motion): the executor leaves the wall rows of r, u, rho,
    #: rho_dev as they were before it ran (also for any tool declaring ``("fluid",)``, such
    #: as particle shifting), and the scheme protocol refuses a scheme tool that declares
    #: "wall" (:mod:`pipesph.engine.stages`)
    kinds: ClassVar[tuple[str, ...] | None] = None
    #: reductions (energies, powers) must read fields of one state, except ``other_states``
    reduction: ClassVar[bool] = False
    other_states: ClassVar[tuple] = ()

    def __init_subclass__(cls, **kwargs):
        """Standard variables named as strings in ``reads``/``writes`` become their
        declarations; a conflicting redeclaration of a standard name raises TypeError."""
        super().__init_subclass__(**kwargs)
        for attr in ("reads", "writes", "accumulates"):
            if attr in vars(cls):
                setattr(cls, attr, resolve(vars(cls)[attr], owner=f"{cls.__module__}."
                                                                  f"{cls.__qualname__}.{attr}"))

    def __init__(self, id: str, params: dict[str, Any] | None = None, context: Any = None):
        self.id = id
        self.context = context
        self._param_values = dict(params or {})
        # params not given fall back to defaults (the builder has checked required ones)
        for pname, p in self.parameters().items():
            if pname not in self._param_values and not p.required:
                self._param_values[pname] = p.default
        self.configure()

    # --- declarations -------------------------------------------------------------------
    @classmethod
    def parameters(cls) -> dict[str, Param]:
        out: dict[str, Param] = {}
        for klass in reversed(cls.__mro__):
            for key, value in vars(klass).items():
                if isinstance(value, Param):
                    out[key] = value
        return out

    @classmethod
    def summary(cls) -> str:
        """The docstring's first paragraph, as one line."""
        doc = (cls.__doc__ or "").strip()
        return " ".join(doc.split("\n\n")[0].split()) if doc else ""

    def configure(self) -> None:
        """Hook: derive attributes from parameters (called at construction)."""

    def validate(self) -> None:
        """Hook: raise ValueError with what was expected when parameters do not fit together."""

    def check_pipeline(self, root: Tool) -> None:
        """Hook: checks that need the whole built tree (raise ValueError)."""

    def inputs(self) -> tuple:
        """Variables read; override when they depend on parameters."""
        return tuple(self.reads)

    def outputs(self) -> tuple:
        """Variables written (the accumulated ones too); override when they depend on
        parameters."""
        return tuple(self.writes) + tuple(self.accumulated())

    def accumulated(self) -> tuple:
        """Fields the tool adds into (they must be written before it runs)."""
        return tuple(self.accumulates)

    # --- life cycle ---------------------------------------------------------------------
    def setup(self, state: State) -> None:
        """Once, before the run (compile kernels, open files)."""

    def run(self, access: Access) -> None:  # pragma: no cover - abstract
        raise NotImplementedError(f"tool {self.name} does not implement run()")

    def finish(self, state: State, ok: bool) -> None:
        """Always called at the end of a run, also after a failure (close files)."""

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} id={self.id!r}>"


class Block(Tool):
    """A tool with a body: sequences, loops and interaction groups.

    ``run_block(access, run_body)`` decides how often the body runs; ``run_body()`` runs it
    once through the engine (so timing, interrupts and errors are handled uniformly).
    """

    #: the class every child must be an instance of
    body_type: ClassVar[type] = Tool
    #: whether an empty body is an error
    requires_body: ClassVar[bool] = True
    #: blocks that run their body themselves in ``run`` (interaction groups); the data-flow
    #: check then treats the block as one tool reading its inputs and writing its outputs
    runs_as_leaf: ClassVar[bool] = False
    #: the block that repeats the time step (resume restarts the run at this block)
    time_loop: ClassVar[bool] = False
    #: blocks whose body runs on a scratch copy of the state (``access.run_on_copy``)
    scratch: ClassVar[bool] = False

    def __init__(self, id, params=None, context=None):
        self.body: list[Tool] = []
        super().__init__(id, params, context)

    def run_block(self, access: Access, run_body) -> None:
        run_body()

    def after_body_inputs(self) -> tuple:
        """Variables the block reads after its body has run (a loop's stop flag)."""
        return ()

    def check_body(self, written: set[str]) -> str | None:
        """Hook: given the names the body writes, return a problem or None (loops use it)."""
        return None


class Sequence(Block):
    """Run the body once, in order (also what ``use = "block"`` expands to)."""

    name = "sequence"
    requires_body = False


def walk(tool: Tool):
    """The tool and every tool nested in it, in execution order (depth first)."""
    yield tool
    if isinstance(tool, Block):
        for child in tool.body:
            yield from walk(child)


def leaves(tool: Tool) -> list[Tool]:
    """The tools nested in ``tool`` that run as a unit (leaf tools and fused groups such as
    an interaction group), in execution order; ``tool`` itself when it is one."""
    return [t for t in walk(tool) if not isinstance(t, Block) or t.runs_as_leaf]


class PairTerm(Tool):
    """A per-pair term of an interaction group.

    ``pair`` is a module-level ``numba.njit`` function::

        pair(i, j, dx, dy, dz, r, h, w, gw, *arrays, *constants) -> tuple of floats

    with ``(dx, dy, dz) = r_i - r_j`` (image of j; ``dz = 0`` in 2-D), ``r = |r_ij|``,
    ``w = W_ij`` and ``gw`` such that ``grad_i W_ij = gw * (dx, dy, dz)``. ``arrays`` are the
    fields of :meth:`inputs` in order, ``constants`` the floats of :meth:`constants`. The
    returned tuple holds one number per scalar field of :meth:`outputs` and three per vector
    field (x, y, z), in order; the group sums them over j (including j = i) into those fields
    (or takes their minimum, ``combine = "min"``).
    """

    pair: ClassVar[Any] = None
    #: how the returned numbers combine over j: "sum" (the SPH sums) or "min" (the group's
    #: accumulator starts at +inf; see :data:`pipesph.neighbours.fused_loop.COMBINES`)
    combine: ClassVar[str] = "sum"
    #: ``{"target field": "own output"}``: the group's result is added into the target right
    #: after the tool that writes it, in the same block (``{"drho_dt": "delta_rho"}``)
    adds_to: ClassVar[dict] = {}
    #: the rows i the term is non-zero on at most, as ``(condition, fields)``: a Python
    #: expression in ``i`` and those fields' arrays (``("kind[i] == 1", ("kind",))``); where
    #: every term of an ordered-pair group declares the same, the other rows are not walked
    #: (their outputs are the start values). ``None``: every row
    rows: ClassVar[tuple[str, tuple[str, ...]] | None] = None
    #: particle kinds (names of :data:`pipesph.engine.standard.KINDS`) without which every
    #: output of the term is its start value (a sum over wall neighbours: 0): in a state
    #: with no particle of any of them (halo rows included) the group leaves the term out
    #: and fills its outputs with the start values, which the loop would have given to the
    #: bit (``term.shifting_wall_normal`` in a run without walls). Empty: always evaluated
    zero_without_kinds: ClassVar[tuple[str, ...]] = ()

    def constants(self) -> tuple[float, ...]:
        return ()

    def n_components(self) -> int:
        return sum(3 if f.is_vector else 1 for f in self.outputs())

    def run(self, access):  # pragma: no cover - guarded by validation
        raise RuntimeError(f"pair term {self.id!r} runs only inside an interaction group")


def declared_fields(variables) -> list[Field]:
    return [v for v in variables if isinstance(v, Field)]


def declared_scalars(variables) -> list[Scalar]:
    return [v for v in variables if isinstance(v, Scalar)]

"""Make a built pipeline a distributed one: place the ``parallel.*`` tools and check that
every tool can run on a share of the particles.

Placement (visible in ``pipesph check --show --ranks N``):

- ``parallel.decompose`` right after the top-level tool that creates the particles (the
  case);
- ``parallel.migrate`` first in the time step;
- ``parallel.halo_select`` before every ``neighbours.cell_list``;
- ``parallel.halo`` before every ``sph.interactions`` group, with the fields the group's
  evaluated terms (and its row filter) read, from their declarations.

Check: a tool that writes scalars while reading particle fields reduces them; unless its
class says ``reduces_across_ranks = True`` (it combines its sums through ``access.comm``),
its scalars would differ from rank to rank, so the run is refused with one line naming the
tool and its plugin.
"""
from __future__ import annotations

from ..engine.build import check_dataflow
from ..engine.errors import PipelineError
from ..engine.tool import Block, Tool, leaves, walk
from ..engine.variables import Field, Scalar
from ..tools.interactions import InteractionGroup
from ..tools.neighbours import CellListSearch
from .tools import Decompose, HaloExchange, HaloSelect, Migrate


class RanksOnly:
    """A stand-in communicator for showing and checking a distributed tree without MPI
    (``pipesph check --ranks N``)."""

    distributed = True
    rank = 0
    is_root = True

    def __init__(self, size: int):
        self.size = size


def distribute(pipeline) -> None:
    """Insert the parallel tools into ``pipeline`` (in place) and check it; the pipeline
    must have been built with ``context.comm`` set (the search then reads the halo plan).
    ``[pipeline] rebalance_above`` (default 1.2) is ``parallel.migrate``'s imbalance limit."""
    ctx = pipeline.context
    root = pipeline.root
    migrate_params = _rebalance(pipeline.document)
    _check_reductions(root)
    creator = next((k for k, t in enumerate(root.body)
                    if any(getattr(x, "creates_particles", False) for x in walk(t))), None)
    if creator is None:
        raise PipelineError("a distributed run needs a case that creates the particles at the "
                            "top level of the pipeline", key="tools")
    root.body.insert(creator + 1, _placed(Decompose("parallel_decompose", {}, ctx)))
    loop = next((t for t in walk(root) if isinstance(t, Block) and t.time_loop), None)
    if loop is not None:
        loop.body.insert(0, _placed(Migrate("parallel_migrate", migrate_params, ctx)))
    for block in [t for t in walk(root) if isinstance(t, Block) and not t.runs_as_leaf]:
        body = []
        for child in block.body:
            if isinstance(child, CellListSearch):
                body.append(_placed(HaloSelect(f"{child.id}_halo_select", {}, ctx)))
            elif isinstance(child, InteractionGroup):
                body.append(_placed(_exchange_for(child, ctx)))
            body.append(child)
        block.body = body
    check_dataflow(root)
    for tool in walk(root):  # again: the writers now record the parallel tools' scalars
        try:
            tool.check_pipeline(root)
        except ValueError as exc:
            raise PipelineError(str(exc), file=getattr(tool, "source", None),
                                tool=tool.id) from None


def _placed(tool: Tool) -> Tool:
    """Where ``pipesph check --show`` says the tool comes from."""
    fields = getattr(tool, "fields", None)
    tool.source = ("placed for MPI" + (f": {', '.join(fields)}" if fields else ""))
    return tool


def _rebalance(doc: dict) -> dict:
    from ..engine.build import value_source
    from ..engine.pipeline_parameters import parameter_values, substitute

    header = doc.get("pipeline", {})
    if "rebalance_above" not in header:
        return {}
    where = value_source(doc, "pipeline.rebalance_above", header["rebalance_above"])
    value = substitute(header["rebalance_above"], parameter_values(doc), file=where, tool=None,
                       key="pipeline.rebalance_above")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 1.0:
        raise PipelineError(f"expected a number >= 1 (max / mean particle count of the ranks), "
                            f"got {value!r}", file=where, key="pipeline.rebalance_above")
    return {"rebalance_above": float(value)}


def _exchange_for(group: InteractionGroup, ctx) -> HaloExchange:
    declared: dict[str, Field] = {}
    for term in group._terms():
        for var in term.inputs():
            if isinstance(var, Field) and var.name != "r":
                declared.setdefault(var.name, var)
    rows = group.row_filter()
    group_reads = {v.name: v for v in group.inputs() if isinstance(v, Field)}
    for name in (rows.args if rows else ()):
        declared.setdefault(name, group_reads.get(name) or Field(name))
    tool = HaloExchange(f"{group.id}_halo", {"fields": list(declared)}, ctx)
    tool._declared = declared
    return tool


def _check_reductions(root: Tool) -> None:
    for tool in leaves(root):
        if getattr(tool, "reduces_across_ranks", False) or getattr(tool, "reads_all", False):
            continue
        reads_fields = any(isinstance(v, Field) for v in tool.inputs())
        scalars = [v.name for v in tool.outputs() if isinstance(v, Scalar)
                   and v.name not in getattr(tool, "counters", ())]
        if reads_fields and scalars:
            plugin = type(tool).__module__.split(".")[0]
            raise PipelineError(
                f"tool {tool.name!r} (from {plugin!r}) writes the scalars {scalars} from "
                "particle fields but does not declare reduces_across_ranks = True: in a "
                "distributed run each rank would compute its own value (combine the sums "
                "with access.comm, see docs/parallel.md, or run it serially)",
                file=getattr(tool, "source", None), tool=tool.id)

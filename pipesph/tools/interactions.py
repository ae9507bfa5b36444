"""The interaction group: the pair terms in its body run fused in one neighbour loop."""
from __future__ import annotations

import numba
import numpy as np

from ..engine.standard import KINDS, resolve
from ..engine.tool import Block, PairTerm
from ..engine.tool_parameters import Param
from ..engine.variables import Field
from ..neighbours.fused_loop import COMBINES, SYMMETRIES, PairFilter, fused_loop

#: each-pair-once loop: particles per chunk (each chunk has its own accumulation buffer).
#: Fixed, so results do not depend on the thread count (resume on another machine, tests
#: in processes with other thread counts); 40k particles give 20 chunks to balance threads.
CHUNK_SIZE = 2048


class InteractionGroup(Block):
    """Sum every pair term of the body over neighbour pairs, in ONE fused numba loop.

    Each term's outputs are zeroed and overwritten (sums include j = i). Two terms may not
    write the same field. The loop is generated and compiled once per set of terms, kernel
    and dimension, and cached on disk.

    ``pairs`` picks the loop. "both": every ordered pair (i, j) is visited from i's side
    (results independent of the thread count). "once": every unordered pair is visited once
    and added to both particles (j's share from the term's swapped call ``pair(j, i, -d)``,
    or from a sign where the term declares an exact symmetry); it needs every term to declare
    ``pair_symmetry`` other than "one-sided" (read with ``getattr``, default "one-sided", so
    plugin terms that say nothing keep the ordered-pair loop). Results equal "both"'s to
    round-off, are bit-for-bit reproducible for a given thread count and differ at round-off
    between thread counts. "auto" (default): "once" where every term declares a symmetry,
    else "both".
    """

    name = "sph.interactions"
    body_type = PairTerm
    runs_as_leaf = True
    #: every output is zeroed and summed anew at each run (the liveness analysis relies on it)
    overwrites_outputs = True
    reads = ("r", "neighbours", "kernel", "h")
    pairs = Param(str, "auto", choices=("auto", "both", "once"),
                  doc="'both': visit every ordered pair; 'once': each unordered pair once, "
                      "added to both particles (needs every term's pair_symmetry); 'auto': "
                      "'once' where every term declares a symmetry")
    wall_pairs = Param(bool, True,
                       doc="false: skip every pair of two non-fluid particles (kind != 0 "
                           "both; wall-wall pairs), whose sums reach only the walls' own rows. "
                           "For groups whose wall rows no tool reads (the rates' sums: the "
                           "schemes never integrate walls, the walls' state is extrapolated "
                           "from the fluid)")

    def _terms(self) -> list[PairTerm]:
        """The terms the loop evaluates: the body less those :meth:`skip_outputs` left out
        and those that are zero without a kind the state lacks (:meth:`_absent_kind_terms`)."""
        return [t for t in self.body if t.id not in self._skipped and t.id not in self._absent]

    def _absent_kind_terms(self, kind: np.ndarray) -> tuple[str, ...]:
        """Ids of the terms declaring ``zero_without_kinds`` none of which ``kind`` holds."""
        wanted = {k for t in self.body for k in getattr(t, "zero_without_kinds", ())}
        present = {k for k in wanted  # one O(N) comparison per kind named (no sort)
                   if kind is None or bool(np.any(kind == KINDS[k]))}
        return tuple(t.id for t in self.body if t.id not in self._skipped
                     and getattr(t, "zero_without_kinds", ())
                     and not present & set(t.zero_without_kinds))

    def _select_terms(self, kind) -> None:
        """Leave out the terms that are zero on this state (a new loop where that changes;
        :meth:`run` fills their outputs with the start values)."""
        absent = self._absent_kind_terms(kind)
        if absent != self._absent:
            self._absent = absent
            self._loop = None

    def skip_outputs(self, unused: set[str]) -> list[str]:
        """Leave out the terms whose outputs are all in ``unused`` (no tool reads them before
        they are written again: :mod:`pipesph.engine.liveness`); returns their ids. The loop
        kind ("both" or "once") stays the one of the full body, so the other outputs do not
        change by a bit."""
        self._skipped = tuple(t.id for t in self.body
                              if t.outputs() and all(v.name in unused for v in t.outputs()))
        self._loop = None
        return list(self._skipped)

    def skipped_terms(self) -> tuple[str, ...]:
        """Ids of the body's terms this group does not evaluate (see :meth:`skip_outputs`)."""
        return self._skipped

    def inputs(self):
        seen, out = set(), []
        by_kind = not self.wall_pairs or any(getattr(t, "zero_without_kinds", ())
                                             for t in self.body)
        reads = (*self.reads, *resolve(("kind",))) if by_kind else self.reads
        for var in (*reads, *(v for t in self.body for v in t.inputs())):
            if var.name not in seen:
                seen.add(var.name)
                out.append(var)
        return tuple(out)

    def outputs(self):
        return tuple(v for t in self.body for v in t.outputs())

    def validate(self):
        seen = {}
        for term in self.body:
            if term.pair is None:
                raise ValueError(f"pair term {term.name!r} defines no pair function")
            for var in term.outputs():
                if var.name in seen:
                    raise ValueError(f"terms {seen[var.name]!r} and {term.id!r} both write "
                                     f"{var.name!r}")
                seen[var.name] = term.id
            combine = getattr(term, "combine", "sum")
            if combine not in COMBINES:
                raise ValueError(f"term {term.id!r}: combine {combine!r} is not one of "
                                 f"{COMBINES}")
            unknown = set(getattr(term, "zero_without_kinds", ())) - set(KINDS)
            if unknown:
                raise ValueError(f"term {term.id!r}: zero_without_kinds names {sorted(unknown)}, "
                                 f"expected particle kinds among {sorted(KINDS)}")
            rows = getattr(term, "rows", None)
            if rows is not None:
                missing = set(rows[1]) - {v.name for v in term.inputs()}
                if missing:
                    raise ValueError(f"term {term.id!r}: its rows condition reads "
                                     f"{sorted(missing)}, which it does not declare in reads")
            sym = self._symmetry(term)
            if combine == "min" and sym == "antisymmetric":
                raise ValueError(f"term {term.id!r}: a 'min' term cannot be antisymmetric")
            if sym not in SYMMETRIES:
                raise ValueError(f"term {term.id!r}: pair_symmetry {sym!r} is not one of "
                                 f"{SYMMETRIES}")
            if self.pairs == "once" and sym == "one-sided":
                raise ValueError(f"key 'pairs': 'once' needs every term to declare a "
                                 f"pair_symmetry, term {term.id!r} is one-sided; expected "
                                 f"'both' or 'auto'")

    @staticmethod
    def _symmetry(term) -> str:
        return getattr(term, "pair_symmetry", "one-sided")

    def symmetries(self) -> list[str] | None:
        """Per-term symmetries (of the evaluated terms) when the each-pair-once loop runs,
        None for ordered pairs; the loop kind is decided on the whole body."""
        syms = [self._symmetry(t) for t in self.body]
        if self.pairs == "both" or not syms or "one-sided" in syms:
            return None
        return [self._symmetry(t) for t in self._terms()]

    def configure(self):
        self._loop = None
        self._skipped: tuple[str, ...] = ()  # set by skip_outputs
        self._absent: tuple[str, ...] = ()   # terms zero on the current state (its kinds)

    def loop_spec(self) -> list[tuple]:
        """The terms as the loop generator takes them: (pair, n_arrays, n_constants,
        vector outputs, combine) each."""
        return [(t.pair, len(t.inputs()), len(t.constants()),
                 [v.is_vector for v in t.outputs()], getattr(t, "combine", "sum"))
                for t in self._terms()]

    def row_filter(self) -> PairFilter | None:
        """The pairs the loop skips: with ``wall_pairs = false`` those of two non-fluid
        particles; and the rows the ordered-pair loop walks, where every evaluated term
        declares the same ``rows`` (:attr:`~pipesph.engine.tool.PairTerm.rows`). None: every
        pair of every row."""
        declared = {getattr(t, "rows", None) for t in self._terms()}
        rows, fields = "", ()
        if len(declared) == 1 and None not in declared and self.symmetries() is None:
            rows, fields = declared.pop()
        condition = "" if self.wall_pairs else "kind[i] == 0 or kind[j] == 0"
        if condition and "kind" not in fields:
            fields = (*fields, "kind")
        if not rows and not condition:
            return None
        return PairFilter(condition=condition, args=tuple(fields), rows=rows)

    def run(self, access):
        cl = access["neighbours"]
        halo = getattr(cl, "halo", None)
        if any(getattr(t, "zero_without_kinds", ()) for t in self.body
               if t.id not in self._skipped):
            kind = access.get("kind")
            if kind is not None and halo is not None and halo.n_halo:
                kind = halo.extended("kind", kind)
            self._select_terms(kind)
            for term in self.body:
                if term.id in self._absent:
                    start = np.inf if getattr(term, "combine", "sum") == "min" else 0.0
                    for v in term.outputs():
                        access[v.name][...] = start
        if not self._terms():  # every output unused here
            return
        if self._loop is None:
            self._syms = self.symmetries()
            self._filter = self.row_filter()
            self._loop = fused_loop(access.ndim, access["kernel"], self.loop_spec(), self._syms,
                                    pair_filter=self._filter)
        if halo is not None and halo.n_halo:  # a distributed run: on owned + halo rows
            self._run_with_halo(access, cl, halo)
            return
        args = self._arguments(access, lambda name: access[name])
        outs = [access[v.name] for t in self._terms() for v in t.outputs()]
        self._call(access, cl, access["r"], args, outs,
                   [access[f] for f in self._filter.args] if self._filter else [])

    def _arguments(self, access, field):
        """The terms' arrays (``field(name)``) and constants, in the loop's order."""
        real = access.real.type
        args = []
        for term in self._terms():
            args += [field(v.name) if isinstance(v, Field) else access[v.name]
                     for v in term.inputs()]
            args += [real(c) for c in term.constants()]
        return args

    def _run_with_halo(self, access, cl, halo):
        """Evaluate on the combined sorted set (:mod:`pipesph.parallel.halo`) and keep the
        owned rows of every output."""
        import numpy as np

        cache = {}

        def field(name):
            if name not in cache:
                cache[name] = halo.extended(name, access[name])
            return cache[name]

        args = self._arguments(access, field)
        n = len(halo.order)
        owned = [access[v.name] for t in self._terms() for v in t.outputs()]
        outs = [np.empty((n,) + o.shape[1:], dtype=o.dtype) for o in owned]
        self._call(access, cl, field("r"), args, outs,
                   [field(f) for f in self._filter.args] if self._filter else [])
        for target, result in zip(owned, outs):
            target[...] = halo.restrict(result)

    def _call(self, access, cl, r, args, outs, filter_args):
        kernel = access["kernel"]
        real = access.real.type
        h = access["h"]
        d = access.ndim
        norm = kernel.norm(d)
        common = (r, cl.cell_of, cl.seg_ptr, cl.seg_start, cl.seg_end, cl.seg_shift,
                  real(h), real(norm / h**d), real(norm / h ** (d + 2)),
                  real(kernel.support * h))
        if self._syms is None:
            self._loop(*common, *filter_args, *args, *outs)
        else:
            # contiguous chunks of CHUNK_SIZE particles (each its own accumulation buffer),
            # handed out dynamically: reproducible whatever the thread count
            # chunks go to the threads one at a time as they free up (load balance on a
            # busy machine); which thread runs a chunk changes no result
            previous = numba.set_parallel_chunksize(1)
            try:
                self._loop(*common, CHUNK_SIZE, *filter_args, *args, *outs)
            finally:
                numba.set_parallel_chunksize(previous)

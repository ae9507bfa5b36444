"""One BLAS thread while pipesph runs: numba runs the hot loops; BLAS only serves small
reductions (``np.dot`` of mass-weighted sums in the energy analysis) and the Anderson
solver's least squares. OpenBLAS threads a long ``np.dot`` and its worker then spins for a
while after every call: on 2 cores that worker took a whole core beside a one-numba-thread
run and made a two-thread run 1.4-1.7x slower (docs/benchmarks.md, "BLAS threads").

The limit is process-wide and stays once set (a sweep's concurrent runs share it);
``PIPESPH_BLAS_THREADS`` sets another count (``0``: leave BLAS as it is).
"""
from __future__ import annotations

import os

from ..engine.errors import PipelineError

ENV = "PIPESPH_BLAS_THREADS"
_applied: int | None = None


def blas_thread_count() -> int:
    """The BLAS thread count pipesph asks for: ``PIPESPH_BLAS_THREADS`` or 1 (0: no limit)."""
    text = os.environ.get(ENV, "1").strip()
    try:
        count = int(text)
    except ValueError:
        count = -1
    if count < 0:
        raise PipelineError(f"environment variable {ENV}: expected a whole number >= 0 "
                            f"(BLAS threads; 0 leaves BLAS as it is), got {text!r}")
    return count


def limit_blas_threads() -> None:
    """Limit every loaded BLAS library to :func:`blas_thread_count` threads (once per count)."""
    global _applied
    count = blas_thread_count()
    if count == 0 or count == _applied:
        return
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=count, user_api="blas")
    _applied = count

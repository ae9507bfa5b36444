"""What the density re-initialisation costs: the 3-D Taylor-Green vortex with and without it.

    NUMBA_NUM_THREADS=1 python benchmarks/reinit_cost.py [--nx 24] [--steps 60] [--repeats 5]

`pipelines/tgv_3d.toml` (Heun, shifting, the energy analysis) with `density_reinit` true and
false. Time per step is the CPU time of this process for the difference of two runs
(``--steps`` more steps than a 5-step run, so set-up and compilation cancel); the two
variants take turns over the repeats and each keeps the least (a shared VM's speed drifts).
With ``reinit_every`` 20 (the default) the extra work is one neighbour search and one
two-term pair sum per 20 steps, and the per-step bookkeeping.
"""
from __future__ import annotations

import argparse
import math

from _common import cpu_step_time, run_case


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nx", type=int, default=24, help="particles per side of the cube")
    p.add_argument("--steps", type=int, default=60, help="timed steps per run")
    p.add_argument("--repeats", type=int, default=5, help="pairs of runs per variant")
    a = p.parse_args()
    variants = {"without": {"density_reinit": False}, "with": {"density_reinit": True}}
    base = {"nx": a.nx, "output_every": 10**6, "checkpoint_every": 10**6, "t_end": 1e9}
    for over in variants.values():  # compile first, the re-initialisation (step 20) included
        run_case("tgv_3d", {**base, **over, "steps": 21})
    best = {name: math.inf for name in variants}
    for _ in range(a.repeats):
        for name, over in variants.items():
            sec, _result = cpu_step_time("tgv_3d", {**base, **over}, a.steps)
            best[name] = min(best[name], sec)
    for name, sec in best.items():
        print(f"{name:8s} re-initialisation: {1e3 * sec:8.2f} CPU ms per step")
    print(f"with / without: x{best['with'] / best['without']:.3f} per step "
          f"({a.nx}^3 particles, {a.repeats} repeats, least of each)")


if __name__ == "__main__":
    main()

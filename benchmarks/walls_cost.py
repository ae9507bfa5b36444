"""What walls cost: the dam break against the Taylor-Green vortex at the same fluid size.

    python benchmarks/walls_cost.py [--nx 100] [--steps 40]

Both runs use Heun (2 rate evaluations per step, and the energy analysis' third), float64,
the threads numba is given (NUMBA_NUM_THREADS). The dam break (``pipesph_walls:
dam_break_heun.toml``: walls, gravity, no shifting) has nx x 2 nx fluid particles; the
Taylor-Green vortex (``pipesph:tgv_heun.toml``) the nearest square number, at the dam
break's h/dx = 2. Time per step is the CPU time of this process (run with
NUMBA_NUM_THREADS=1: then it is the run's own work even on a shared machine) of the
difference of two runs (``--steps`` more steps than a 5-step run), so set-up, compilation
and the writers' first records cancel; the cases take turns, and each keeps the least of
``--repeats`` such pairs; then, per kind of tool (``--profile``'s ids less their place),
the least wall time per step over the repeats, side by side. Pairs are counted on the initial particles within the
kernel support (i < j, periodic images included): a wall particle's cost should be its
share of pairs, so the figure to compare is the time per pair evaluated (the rates' sums
skip wall-wall pairs: walls.toml sets ``wall_pairs = false``).
"""
from __future__ import annotations

import argparse
import math

import numpy as np
from _common import cpu_step_time, run_case


def pairs_of(state) -> tuple[int, int, int]:
    """(fluid-fluid, fluid-wall, wall-wall) pairs closer than the kernel support."""
    from pipesph.neighbours.cell_list import build_cell_list, neighbour_pairs

    r = np.ascontiguousarray(state.fields["r"])
    kind = state.fields["kind"]
    support = float(state.scalars["support"])
    box = state.box
    cl = build_cell_list(r, support, box.periodic, box.lo, box.hi)
    i, j = neighbour_pairs(r[cl.order], cl, support)[:2]
    once = i < j  # the listing has every ordered pair and i == j
    ki, kj = kind[cl.order][i[once]], kind[cl.order][j[once]]
    walls = (ki != 0).astype(int) + (kj != 0).astype(int)
    return tuple(int(np.count_nonzero(walls == w)) for w in (0, 1, 2))


def tool_times(result, steps: int) -> dict[str, float]:
    """Seconds per step of each kind of tool in the time loop (the profile's ids less their
    place: ``time.integrate.eval_n.sums`` -> ``integrate sums``; ``analysis sums``)."""
    out: dict[str, float] = {}
    for tid, _calls, sec in result.executor.profile():
        parts = tid.split(".")
        if parts[0] != "time":
            continue
        where = "analysis " if "analysis" in parts else "integrate " if "integrate" in parts else ""
        key = where + parts[-1]
        out[key] = out.get(key, 0.0) + sec / steps
    return out


def print_profile(names, profiles) -> None:
    """Per tool kind, the least ms per step over the repeats, for each case side by side."""
    keys = sorted({k for prof in profiles for k in prof},
                  key=lambda k: -max(prof.get(k, 0.0) for prof in profiles))
    print(f"\n{'tool (least of the repeats)':32s}" + "".join(f"{n:>16s}" for n in names))
    for key in keys:
        print(f"{key:32s}" + "".join(f"{1e3 * prof.get(key, 0.0):13.2f} ms" for prof in profiles))
    print(f"{'sum':32s}" + "".join(f"{1e3 * sum(prof.values()):13.2f} ms" for prof in profiles))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nx", type=int, default=100, help="dam break: fluid particles across L")
    p.add_argument("--steps", type=int, default=40, help="timed steps per run")
    p.add_argument("--repeats", type=int, default=5, help="pairs of runs per case (least kept)")
    a = p.parse_args()
    n_tgv = int(round(math.sqrt(2 * a.nx * a.nx)))
    cases = [
        ("dam break", "pipesph_walls:dam_break_heun.toml", {"nx": a.nx}),
        ("Taylor-Green", "pipesph:tgv_heun.toml", {"nx": n_tgv, "h_over_dx": 2.0}),
    ]
    for _name, pipeline, over in cases:
        # warm the kernels' cache first: the timed pairs of runs must not compile
        run_case(pipeline, {**over, "steps": 1, "output_every": 10**6})
    # the cases take turns, repeat after repeat, so a drift in the machine's speed (a shared
    # VM) reaches both; the least time of each case is kept
    best = {name: (math.inf, None) for name, _p, _o in cases}
    profiles: dict[str, dict[str, float]] = {name: {} for name, _p, _o in cases}
    for _ in range(a.repeats):
        for name, pipeline, over in cases:
            sec, result = cpu_step_time(pipeline, over, a.steps)
            if sec < best[name][0]:
                best[name] = (sec, result.state)
            # the long run's profile (5 + steps steps), per tool the least over the repeats
            for key, value in tool_times(result, 5 + a.steps).items():
                profiles[name][key] = min(profiles[name].get(key, math.inf), value)
    rows = []
    for name, _pipeline, _over in cases:
        sec, state = best[name]
        kind = state.fields["kind"]
        fluid, wall = int(np.count_nonzero(kind == 0)), int(np.count_nonzero(kind != 0))
        ff, fw, ww = pairs_of(state)
        rows.append((name, fluid, wall, ff, fw, ww, sec))
    print(f"{'case':14s} {'fluid':>7s} {'wall':>6s} {'f-f pairs':>10s} {'f-w pairs':>10s} "
          f"{'w-w pairs':>10s} {'CPU ms/step':>11s} {'fluid-steps/s':>14s} {'ns/pair-step':>13s}")
    for name, fluid, wall, ff, fw, ww, sec in rows:
        # the rates' sums skip wall-wall pairs (walls.toml: wall_pairs = false): per pair
        # evaluated there, fluid-fluid and fluid-wall
        print(f"{name:14s} {fluid:7d} {wall:6d} {ff:10d} {fw:10d} {ww:10d} {1e3 * sec:11.2f} "
              f"{fluid / sec:14.4g} {1e9 * sec / (ff + fw):13.3g}")
    db, tg = rows
    share = (db[3] + db[4]) / tg[3]
    print(f"dam break / Taylor-Green: time per step x{db[6] / tg[6]:.2f}, pairs evaluated "
          f"x{share:.2f} (x{share + db[5] / tg[3]:.2f} with the skipped wall-wall ones), "
          f"time per pair x{db[6] / tg[6] / share:.2f}, "
          f"fluid particle-steps/s x{(db[1] / db[6]) / (tg[1] / tg[6]):.2f}")
    print_profile([name for name, _p, _o in cases], [profiles[name] for name, _p, _o in cases])


if __name__ == "__main__":
    main()

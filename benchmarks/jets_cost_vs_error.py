"""Cost against energy error on the jets (paper Sec. 5.1; issues 7.2 and 9.4).

For each scheme configuration: rate evaluations (per step and per unit t c0/L), wall time,
|dE*| of the total and kinetic energy at t c0/L = 1 and 2, max R_Dt*, max R_gradgamma*, and
the velocity error at the end against a fine-step reference (Heun at a small Co).

    python benchmarks/jets_cost_vs_error.py --nx 40 [--quick] [--csv out.csv]
"""
from __future__ import annotations

import argparse

from _common import max_abs, print_table, run_case, value_at, velocity_error


def configurations(quick: bool):
    cos = [0.5, 0.1, 0.05] if quick else [0.5, 0.25, 0.1, 0.05, 0.025, 0.01, 0.005, 0.0025]
    for scheme in ("euler", "heun"):
        for co in cos:
            yield scheme, f"Co={co}", {"courant": co}
    yield "implicit_midpoint", "bell M=10", {"courant": 0.5, "iterations": 10}
    yield "implicit_midpoint", "bell M=30", {"courant": 0.5, "iterations": 30}
    for tol in ([1e-6] if quick else [1e-4, 1e-6, 1e-8, 1e-10]):
        yield "implicit_midpoint", f"anderson tol={tol:g}", {
            "courant": 0.5, "solver": "anderson", "tolerance": tol, "iterations": 60}
    yield "implicit_midpoint", "fixed point f=1 tol=1e-10", {
        "courant": 0.5, "solver": "constant", "relaxation": 1.0, "tolerance": 1e-10,
        "iterations": 100}
    for co in ([0.5, 2.0] if quick else [0.5, 1.0, 2.0, 4.0]):
        yield "implicit_midpoint_exact", f"exact Co={co}", {"courant": co}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=40)
    ap.add_argument("--periods", type=float, default=2.0, help="end time in units of L/c0")
    ap.add_argument("--quick", action="store_true", help="fewer configurations")
    ap.add_argument("--reference-courant", type=float, default=0.005)
    ap.add_argument("--csv", default=None)
    args = ap.parse_args()
    t_end = args.periods * 0.01  # L / c0 = 0.01 s
    base = {"nx": args.nx, "t_end": t_end, "output_every": 10**6, "checkpoint_every": 10**6}
    # warm-up: compile every kernel before timing
    for name in ("euler", "heun", "implicit_midpoint", "implicit_midpoint_exact"):
        run_case(name, {**base, "t_end": 1e-4, "solver": "anderson"}
                 if name.startswith("implicit") else {**base, "t_end": 1e-4})
    ref, _, ref_wall, _ = run_case("heun", {**base, "courant": args.reference_courant,
                                            "analysis": False})
    print(f"jets nx={args.nx} (N={args.nx**2}), t c0/L = {args.periods}; reference: Heun "
          f"Co={args.reference_courant} ({ref_wall:.1f} s)")
    rows = []
    for scheme, label, extra in configurations(args.quick):
        result, series, wall, failure = run_case(scheme, {**base, **extra})
        s = result.state.scalars if result else {}
        evals = s.get("rate_evaluations", 0) - s.get("analysis_evaluations", 0)
        rows.append({
            "scheme": scheme, "config": label,
            "evals_per_unit": evals / args.periods if result else float("nan"),
            "wall_s": wall,
            "dE_total_1": abs(value_at(series, "dE_total_star", 0.01)),
            "dE_total_2": abs(value_at(series, "dE_total_star", 0.02)),
            "dE_k_1": abs(value_at(series, "dE_k_star", 0.01)),
            "dE_k_2": abs(value_at(series, "dE_k_star", 0.02)),
            "max_dE_total": max_abs(series, "dE_total_star"),
            "max_R_dt": max_abs(series, "R_dt_star"),
            "max_R_gg": max_abs(series, "R_gradgamma_star"),
            "u_error": velocity_error(result.state if result else None, ref.state if ref else None),
            "status": failure or "ok",
        })
        print_table(rows[-1:], COLUMNS)  # progress: each row as it is measured
    print()
    print_table(rows, COLUMNS, args.csv)


COLUMNS = [("scheme", ""), ("config", ""), ("evals_per_unit", ".0f"), ("wall_s", ".2f"),
           ("dE_total_1", ".2e"), ("dE_total_2", ".2e"), ("dE_k_1", ".2e"), ("dE_k_2", ".2e"),
           ("max_dE_total", ".2e"), ("max_R_dt", ".2e"), ("max_R_gg", ".2e"),
           ("u_error", ".2e"), ("status", "")]

if __name__ == "__main__":
    main()

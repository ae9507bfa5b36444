"""pipesph against PySPH on the Taylor-Green vortex, side by side, in one invocation.

The problem is PySPH's ``pysph/examples/taylor_green.py``: L = U = rho0 = 1, c0 = 10,
Re = 100, to t = 0.25, run on 2 threads (``--openmp``, OMP_NUM_THREADS); pipesph runs its own
Taylor-Green case (``pipesph:tgv_<scheme>.toml``) on the same physical problem through
``--set`` (NUMBA_NUM_THREADS). Every run is a subprocess of this script. Each configuration
first runs once for a few steps (``first s``: start-up plus any compilation of kernels not yet
in the codes' caches), then the timed runs go round the configurations in turn, so that a
change in the machine's load hits both codes alike.

Error at the final time, the exact field at the particles' final positions
(``benchmarks/_tgv_metric.py``): L1 = sum |vmag - vmag_exact| / sum vmag_exact, and, to tell
a decay error from noise, ``amp`` (least-squares amplitude over the exact one),
``L1_fit`` (L1 against the exact field scaled by ``amp``) and ``L1_smooth`` (L1 of the
Gaussian-smoothed fields, sigma = dx).

    python benchmarks/pysph_tgv.py --pysph-python /work/pysph/venv/bin/python
    python benchmarks/pysph_tgv.py --quick                 # PySPH from PIPESPH_PYSPH_PYTHON
    python benchmarks/pysph_tgv.py --config pipesph:heun:50:4:courant=0.25 pysph:edac:50:3

A configuration is ``CODE:SCHEME:NX:H_OVER_DX[:NAME=VALUE,...]``: for pipesph the scheme is
the ``tgv_<scheme>`` pipeline and each NAME=VALUE one more ``--set`` (``with=FILE`` adds a
modifier file, ``viscosity=monaghan_cleary`` swaps the Morris term for Monaghan-Cleary's,
``eta2=X`` sets the viscous term's regularisation eta^2, in units of h^2);
for PySPH the scheme is the example's ``--scheme`` and each NAME=VALUE the option
``--NAME VALUE``. Without a PySPH interpreter (neither ``--pysph-python`` nor
PIPESPH_PYSPH_PYTHON) the PySPH configurations are skipped with a message and the pipesph
ones still run.

Wall time (``wall s``) is the subprocess from its start to the end of the simulation: for
pipesph the whole ``pipesph run`` (start-up, loading compiled kernels, the run, writing the
final snapshot); for PySPH the example's start-up and ``app.run()`` (its post-processing, done
after the clock stops, only feeds the ``pysph l1`` cross-check). ``solver s`` is each code's
own figure: pipesph's run time (run.json), PySPH's "Run took".
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
METRIC = HERE / "_tgv_metric.py"
sys.path.insert(0, str(HERE))
from _side_by_side import add_options, pysph_skipped  # noqa: E402

# The physical problem of PySPH's example (its module constants and defaults).
PROBLEM = {"L": 1, "U0": 1, "Re": 100, "c0": 10, "t_end": 0.25}
PIPESPH_P0 = 3.0  # tgv.toml's background pressure 3 rho0 U0^2, with rho0 = U0 = 1

# pipesph as shipped (tgv.toml: p0 = 3 rho0 U0^2, Morris eta2 = 0.01, Co = 0.5) and with the
# settings of docs/pysph_comparison.md (no background pressure, eta2 = 0, Co = 1).
TUNED = "p0=0,eta2=0,courant=1.0"
DEFAULT = [
    "pysph:edac:50:2", "pipesph:heun:50:4",
    "pysph:edac:50:3", f"pipesph:heun:50:4:{TUNED}",
    "pysph:edac:100:2", f"pipesph:heun:60:4:{TUNED}", f"pipesph:heun:70:4:{TUNED}",
    "pysph:edac:100:3", "pipesph:heun:100:4",
    f"pipesph:heun:100:4:{TUNED}",
]
QUICK = ["pysph:edac:50:3", "pipesph:heun:50:4", f"pipesph:heun:70:4:{TUNED}"]

MONAGHAN_CLEARY = """\
[pipeline]
description = "Monaghan-Cleary viscous term in place of Morris's"

[[edit]]
op = "replace"
target = "viscosity"
  [[edit.tools]]
  id = "viscosity"
  tool = "term.viscosity_monaghan_cleary"
"""

# The viscous term's regularisation r^2 + eta2 h^2 (default eta2 = 0.01, in units of h^2).
ETA2 = """\
[pipeline]
description = "eta2 of the viscous term"

[[edit]]
op = "set"
target = "viscosity"
params = {{ eta2 = {value!r} }}
"""

# PySPH child: the example's own application; the clock stops when app.run() returns.
PYSPH_CHILD = r"""
import json, sys, time
from pysph.examples.taylor_green import TaylorGreen
app = TaylorGreen(fname="taylor_green")
app.run(sys.argv[1:])
end = time.time()
own = None
try:
    import matplotlib  # noqa: F401  (the example's post-processing plots)
    app.post_process(app.info_filename)
    own = True
except Exception as exc:
    own = repr(exc)
print("PYSPH_CHILD " + json.dumps({"end": end, "post_process": own}))
"""


class Config:
    def __init__(self, spec: str):
        parts = spec.split(":")
        if len(parts) not in (4, 5) or parts[0] not in ("pipesph", "pysph"):
            raise SystemExit(f"bad configuration {spec!r}: expected "
                             "CODE:SCHEME:NX:H_OVER_DX[:NAME=VALUE,...], CODE pipesph or pysph")
        self.spec = spec
        self.code, self.scheme = parts[0], parts[1]
        self.nx, self.hdx = int(parts[2]), float(parts[3])
        self.extra: dict[str, str] = {}
        if len(parts) == 5 and parts[4]:
            for item in parts[4].split(","):
                name, _, value = item.partition("=")
                if not value:
                    raise SystemExit(f"bad NAME=VALUE {item!r} in {spec!r}")
                self.extra[name] = value

    @property
    def label(self) -> str:
        extra = ",".join(f"{k}={v}" for k, v in self.extra.items())
        return f"{self.scheme}" + (f" {extra}" if extra else "")


def pipesph_command(cfg: Config, out: Path, t_end: float, tmp: Path,
                    extra_sets: list[str] = ()) -> list[str]:
    exe = Path(sys.executable).with_name("pipesph")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-c",
                                             "import sys; from pipesph.cli import main; "
                                             "sys.exit(main())"]
    values = {**PROBLEM, "t_end": t_end, "nx": cfg.nx, "h_over_dx": cfg.hdx, "p0": PIPESPH_P0,
              "analysis": "false", "output_every": 10**9, "checkpoint_every": 10**9}
    modifiers = []
    for name, value in cfg.extra.items():
        if name == "with":
            modifiers.append(value)
        elif name == "eta2":
            path = tmp / f"eta2_{value}.toml"
            path.write_text(ETA2.format(value=float(value)))
            modifiers.append(str(path))
        elif name == "viscosity":
            if value != "monaghan_cleary":
                raise SystemExit(f"viscosity={value}: only monaghan_cleary is known")
            path = tmp / "monaghan_cleary.toml"
            path.write_text(MONAGHAN_CLEARY)
            modifiers.append(str(path))
        else:
            values[name] = value
    cmd += ["run", f"pipesph:tgv_{cfg.scheme}.toml", "--out", str(out), "--overwrite", "-qq"]
    for name, value in values.items():
        cmd += ["--set", f"{name}={value}"]
    for item in extra_sets:
        cmd += ["--set", item]
    for mod in modifiers:
        cmd += ["--with", mod]
    return cmd


def pysph_command(cfg: Config, python: str, out: Path, t_end: float) -> list[str]:
    if cfg.extra.get("re", PROBLEM["Re"]) != PROBLEM["Re"]:
        raise SystemExit("the PySPH configurations keep Re = 100 (the metric assumes it)")
    cmd = [python, "-c", PYSPH_CHILD, "--scheme", cfg.scheme, "--nx", str(cfg.nx),
           "--hdx", repr(cfg.hdx), "--re", str(PROBLEM["Re"]), "--tf", repr(t_end),
           "--openmp", "--pfreq", str(10**9), "-d", str(out)]
    for name, value in cfg.extra.items():
        cmd += [f"--{name}", value]
    return cmd


def run_one(cfg: Config, args, out: Path, t_end: float, tmp: Path) -> dict:
    """One subprocess run; returns wall time, the code's own time and the metric (or error)."""
    if out.exists():
        shutil.rmtree(out)
    env = dict(os.environ)
    if cfg.code == "pipesph":
        env["NUMBA_NUM_THREADS"] = str(args.threads)
        cmd = pipesph_command(cfg, out, t_end, tmp, args.pipesph_set)
    else:
        env["OMP_NUM_THREADS"] = str(args.threads)
        env.setdefault("MPLCONFIGDIR", str(tmp / "mpl"))
        if args.pysph_home:
            env["HOME"] = args.pysph_home
        cmd = pysph_command(cfg, args.pysph_python, out, t_end)
    start = time.time()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    stop = time.time()
    shown = cmd[:2] + ["'<script>'"] + cmd[3:] if cmd[1] == "-c" else cmd
    row = {"code": cfg.code, "scheme": cfg.label, "nx": cfg.nx, "h/dx": cfg.hdx,
           "cmd": " ".join(shown)}
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        row["error"] = f"exit {proc.returncode}: {' | '.join(tail)}"
        return row
    if cfg.code == "pysph":
        child = [ln for ln in proc.stdout.splitlines() if ln.startswith("PYSPH_CHILD ")]
        info = json.loads(child[-1].split(" ", 1)[1]) if child else {"end": stop}
        row["wall"] = info["end"] - start
        took = [ln for ln in proc.stdout.splitlines() if "Run took" in ln]
        if took:
            row["solver"] = float(took[-1].split(":")[1].split()[0])
        metric_cmd = [args.pysph_python, str(METRIC), "pysph", str(out), "--re",
                      str(PROBLEM["Re"])]
    else:
        row["wall"] = stop - start
        metric_cmd = [sys.executable, str(METRIC), "pipesph", str(out)]
    met = subprocess.run(metric_cmd, capture_output=True, text=True, env=env)
    if met.returncode != 0:
        row["error"] = "metric failed: " + " | ".join(met.stderr.strip().splitlines()[-2:])
        return row
    m = json.loads(met.stdout.strip().splitlines()[-1])
    row.update({k: m[k] for k in ("L1", "amp", "L1_fit", "L1_smooth", "vmax_ratio", "steps",
                                  "t", "n")})
    if cfg.code == "pipesph":
        row["solver"] = m["solver_s"]
        row["evals"] = m["evals"]
    else:
        row["pysph_l1"] = m.get("pysph_l1", float("nan"))
    return row


COLUMNS = [("code", "", 7), ("scheme", "", 24), ("nx", "d", 4), ("h/dx", "g", 4),
           ("wall", ".1f", 7), ("solver", ".1f", 7), ("first", ".1f", 6), ("steps", "d", 5),
           ("L1", ".5f", 8), ("amp", ".4f", 7), ("L1_fit", ".5f", 8), ("L1_smooth", ".5f", 9),
           ("vmax_ratio", ".4f", 10), ("pysph_l1", ".5f", 8)]
HEADERS = {"wall": "wall s", "solver": "solver s", "first": "first s"}


def print_table(rows: list[dict]):
    print("  ".join(HEADERS.get(k, k).rjust(w) for k, _, w in COLUMNS))
    for row in rows:
        cells = []
        for key, fmt, w in COLUMNS:
            v = row.get(key, "")
            cells.append((format(v, fmt) if isinstance(v, (int, float)) and fmt else str(v))
                         .rjust(w))
        print("  ".join(cells))
        if "error" in row:
            print(f"    {row['code']} {row['scheme']} nx {row['nx']}: {row['error']}")
    sys.stdout.flush()


def load_average() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", nargs="+", default=None, metavar="SPEC",
                    help="configurations CODE:SCHEME:NX:H_OVER_DX[:NAME=VALUE,...]")
    ap.add_argument("--quick", action="store_true", help=f"only {' '.join(QUICK)}")
    add_options(ap)
    ap.add_argument("--repeat", type=int, default=1, help="timed runs per configuration "
                    "(the table keeps the fastest)")
    ap.add_argument("--t-end", type=float, default=PROBLEM["t_end"])
    ap.add_argument("--warm-steps", type=int, default=5,
                    help="length of the first (compiling) run, in steps; 0: no first run")
    ap.add_argument("--json", default=None, help="also write the rows as JSON to this file")
    args = ap.parse_args()

    specs = args.config or (QUICK if args.quick else DEFAULT)
    configs = [Config(s) for s in specs]
    if args.only:
        configs = [c for c in configs if c.code == args.only]
    if any(c.code == "pysph" for c in configs):
        why = pysph_skipped(args)
        if why:
            print(why)
            configs = [c for c in configs if c.code != "pysph"]
    if not configs:
        return 0

    tmp = Path(tempfile.mkdtemp(prefix="pysph-tgv-"))
    base = Path(args.keep) if args.keep else tmp
    base.mkdir(parents=True, exist_ok=True)
    print(f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}, load average {load_average()}, "
          f"{args.threads} threads, t_end {args.t_end}")
    first = {}
    if args.warm_steps > 0:
        for i, cfg in enumerate(configs):
            # a few of the configuration's own steps: dt = Co dx / c0 (pipesph, Co = 0.5) or
            # 0.25 h / (c0 + U) (PySPH)
            dx = 1.0 / cfg.nx
            dt = (0.25 * cfg.hdx * dx / (PROBLEM["c0"] + 1) if cfg.code == "pysph" else
                  float(cfg.extra.get("courant", 0.5)) * dx / float(cfg.extra.get("c0", 10)))
            row = run_one(cfg, args, base / f"first_{i}", args.warm_steps * dt, tmp)
            first[i] = row.get("wall", float("nan"))
            status = row.get("error", "ok")
            print(f"first run {cfg.code} {cfg.label} nx {cfg.nx} h/dx {cfg.hdx:g}: "
                  f"{first[i]:.1f} s ({status})", flush=True)
    best: dict[int, dict] = {}
    for rep in range(args.repeat):
        for i, cfg in enumerate(configs):
            row = run_one(cfg, args, base / f"run_{i}", args.t_end, tmp)
            row["first"] = first.get(i, float("nan"))
            row["load"] = load_average()
            print(f"[{rep + 1}/{args.repeat}] {cfg.code} {cfg.label} nx {cfg.nx} h/dx "
                  f"{cfg.hdx:g}: wall {row.get('wall', float('nan')):.1f} s, L1 "
                  f"{row.get('L1', float('nan')):.5f}, load {row['load']}"
                  + (f" ({row['error']})" if "error" in row else ""), flush=True)
            if i not in best or row.get("wall", 1e300) < best[i].get("wall", 1e300):
                best[i] = row
    rows = [best[i] for i in range(len(configs))]
    print()
    print(f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}, load average {load_average()}")
    print_table(rows)
    print("\ncommands:")
    for row in rows:
        print(f"  {row['cmd']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The standard variables: every name tools share, declared once (units, dims, dtype, doc).

Tools refer to them by name, ``reads = ("m", "rho", "u")``; the declaration comes from here
(the way xarray-simlab's processes refer to foreign variables). A tool that declares a
standard name itself must declare it exactly as here: anything else is an error naming the
tool. Variables that belong to one tool family (an Anderson work array, a plugin's delta-SPH
diffusion) are declared by that tool as :class:`Field`/:class:`Scalar` objects.

The stored density is ``rho_dev = rho - rho0`` (keeps its relative precision in float32);
``rho`` is derived from it, by the tools that write ``rho_dev``, in the same kernel.
"""
from __future__ import annotations

from .variables import Field, Resource, Scalar, vector

_DECLARATIONS = (
    # particles: what a case creates
    vector("r", units="m", doc="particle position"),
    vector("u", units="m s-1", doc="velocity"),
    Field("m", units="kg", doc="particle mass"),
    Field("rho", units="kg m-3", doc="density rho = rho0 + rho_dev (derived from rho_dev)"),
    Field("rho_dev", units="kg m-3",
          doc="density deviation rho - rho0: the stored, integrated density"),
    Field("id", units="1", doc="original particle number", dtype="int64"),
    Field("kind", units="1", dtype="int32",
          doc="particle kind: 0 fluid, 1 wall (KINDS; the schemes integrate fluid only)"),
    Field("p", units="Pa", doc="pressure"),
    Scalar("dx", units="m", doc="initial particle spacing"),
    Scalar("rho0", units="kg m-3", doc="reference density of the case (rho_dev = rho - rho0)"),
    # discretisation
    Scalar("h", units="m", doc="smoothing length"),
    Scalar("support", units="m", doc="kernel support radius"),
    Resource("kernel", doc="the smoothing kernel"),
    Resource("neighbours", doc="cell-linked list of the current positions"),
    # time
    Scalar("t", units="s", doc="simulated time"),
    Scalar("dt", units="s", doc="time step"),
    Scalar("step", units="1", doc="completed time steps", dtype="int64"),
    # operators (sums of the interaction group)
    Field("gamma", units="1", doc="Shepard factor"),
    vector("grad_gamma", units="m-1", doc="gradient of the Shepard factor"),
    Field("div_u", units="s-1", doc="velocity divergence"),
    vector("grad_p", units="Pa m-1", doc="antisymmetric pressure gradient"),
    vector("lap_u", units="m-1 s-1", doc="Laplacian of the velocity"),
    Field("r_min", units="m",
          doc="distance to the nearest other particle inside the kernel support (inf: none)"),
    # particle distribution
    Scalar("min_pair_distance", units="1",
           doc="smallest distance between two particles over dx, at the step's last rate "
               "evaluation"),
    # rates
    vector("du_dt", units="m s-2", doc="SPH acceleration <du/dt>"),
    Field("drho_dt", units="kg m-3 s-1", doc="SPH density rate <drho/dt>"),
    Scalar("rate_evaluations", units="1", doc="rate evaluations so far", dtype="int64"),
    # the scheme protocol: start of step and the step's increments
    vector("r_n", units="m", doc="position at the start of the step"),
    vector("u_n", units="m s-1", doc="velocity at the start of the step"),
    Field("rho_n", units="kg m-3", doc="density at the start of the step"),
    Field("rho_dev_n", units="kg m-3", doc="density deviation at the start of the step"),
    vector("Dr_Dt", units="m s-1", doc="position increment rate of the step (r^{n+1}-r^n)/dt"),
    vector("Du_Dt", units="m s-2", doc="a-posteriori acceleration (u^{n+1}-u^n)/dt"),
    Field("Drho_Dt", units="kg m-3 s-1", doc="a-posteriori density rate (rho^{n+1}-rho^n)/dt"),
    # energy analysis
    Field("e_gradgamma", units="J kg-1",
          doc="specific energy exchanged by the grad(gamma) term, integrated (Eq. 52)",
          initial=0.0),
)

STANDARD: dict[str, Field | Scalar | Resource] = {v.name: v for v in _DECLARATIONS}

#: values of the field ``kind`` (particles.nc's flag_values / flag_meanings)
KINDS: dict[str, int] = {"fluid": 0, "wall": 1}


def std(name: str):
    """The standard declaration of ``name``; KeyError with the known names otherwise."""
    try:
        return STANDARD[name]
    except KeyError:
        import difflib

        close = difflib.get_close_matches(name, list(STANDARD), n=2)
        hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
        raise KeyError(f"{name!r} is not a standard variable{hint}; declare it with "
                       "Field(...) or Scalar(...)") from None


def resolve(items, owner: str = "") -> tuple:
    """Declarations for ``items`` (names of standard variables or declaration objects);
    a declaration of a standard name that differs from the standard one raises TypeError."""
    out = []
    for item in items:
        if isinstance(item, str):
            try:
                out.append(std(item))
            except KeyError as exc:
                raise TypeError(f"{owner}: {exc.args[0]}") from None
            continue
        known = STANDARD.get(getattr(item, "name", None))
        if known is not None and not compatible(item, known):
            raise TypeError(f"{owner} declares {item!r}, but {item.name!r} is a standard "
                            f"variable declared as {known!r} (pipesph.engine.standard); refer "
                            f"to it by name")
        out.append(known if known is not None else item)
    return tuple(out)


def compatible(a, b) -> bool:
    """Same kind, dims, dtype and units (docs may differ)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, Resource):
        return True
    same = a.units == b.units and a.dtype == b.dtype
    if isinstance(a, Field):
        same = same and a.dims == b.dims and a.width == b.width
    return same

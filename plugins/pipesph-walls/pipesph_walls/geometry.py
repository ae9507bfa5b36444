"""Particle layouts of walls and fluid blocks from boxes (2-D and 3-D).

Conventions (Adami, Hu & Adams 2012 layout, as PySPH builds it): a tank is given by its
inner box [lo, hi] (the wall surfaces); wall particles fill a band of ``layers`` lattice
layers behind every surface, at depths (j - 1/2) dx, corners included; fluid particles fill
boxes on a cell-centred lattice, so a fluid block that touches a wall surface has its first
layer dx/2 in front of it and the fluid-wall gap is exactly dx. Every array is float64,
positions (N, d) in m, normals (N, d) unit vectors pointing into the tank.
"""
from __future__ import annotations

import math

import numpy as np


def default_layers(support: float, dx: float) -> int:
    """Wall layers a kernel of radius ``support`` [m] needs at spacing ``dx``: ceil(support/dx).

    A fluid particle dx/2 in front of the surface sees down to a depth support - dx/2, and
    the layers sit at depths (j - 1/2) dx, so ceil(support / dx) layers cover its support.
    """
    return int(math.ceil(support / dx - 1e-9))


def block(lo, hi, dx: float) -> np.ndarray:
    """Cell-centred lattice filling the box [lo, hi] (d,) at spacing dx: (N, d)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    counts = np.rint((hi - lo) / dx).astype(int)
    if np.any(counts < 1) or np.any(np.abs(counts * dx - (hi - lo)) > 1e-6 * dx):
        raise ValueError(f"box {lo.tolist()}..{hi.tolist()} is not a whole number of "
                         f"spacings dx = {dx:g} along every axis")
    axes = [lo[a] + (np.arange(c) + 0.5) * dx for a, c in enumerate(counts)]
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def tank_walls(lo, hi, dx: float, layers: int, open_top: bool = True,
               up_axis: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Wall particles of a box tank with inner box [lo, hi]: (positions (M, d), normals (M, d)).

    ``layers`` lattice layers behind every face (the top face too unless ``open_top``; the
    top is the last axis unless ``up_axis`` says otherwise), edges and corners filled. The
    normal of a wall particle points from it to the nearest point of the inner box.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ndim = lo.size
    up = ndim - 1 if up_axis is None else int(up_axis)
    if layers < 1:
        raise ValueError(f"a wall needs at least one layer, got {layers}")
    outer_lo = lo - layers * dx
    outer_hi = hi + layers * dx
    if open_top:
        outer_hi[up] = hi[up]
    r = block(outer_lo, outer_hi, dx)
    inside = np.all((r > lo) & (r < hi), axis=1)
    r = r[~inside]
    nearest = np.clip(r, lo, hi)
    d = nearest - r
    norm = np.linalg.norm(d, axis=1)
    n = d / norm[:, None]
    return r, n


def inside_any(r: np.ndarray, boxes) -> np.ndarray:
    """Mask (N,) of the points inside any of ``boxes`` (a list of (lo, hi)), faces excluded."""
    mask = np.zeros(len(r), dtype=bool)
    for lo, hi in boxes:
        mask |= np.all((r > np.asarray(lo, float)) & (r < np.asarray(hi, float)), axis=1)
    return mask


def box_overlap_problem(fluid_lo, fluid_hi, inner_lo, inner_hi) -> str | None:
    """Why a fluid box does not fit inside a tank's inner box, or None."""
    f_lo, f_hi = np.asarray(fluid_lo, float), np.asarray(fluid_hi, float)
    i_lo, i_hi = np.asarray(inner_lo, float), np.asarray(inner_hi, float)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(i_hi - i_lo))))
    if np.any(f_hi <= f_lo):
        return f"an empty fluid box {f_lo.tolist()}..{f_hi.tolist()}"
    if np.any(f_lo < i_lo - tol) or np.any(f_hi > i_hi + tol):
        return (f"the fluid box {f_lo.tolist()}..{f_hi.tolist()} overlaps the walls of the "
                f"tank {i_lo.tolist()}..{i_hi.tolist()}")
    return None

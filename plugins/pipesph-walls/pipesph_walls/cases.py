"""Cases with solid walls: a hydrostatic tank, a dam break and a lid-driven cavity (2-D, 3-D).

Each case builds its tank from boxes (:mod:`.geometry`): the wall band has ``layers``
lattice layers, by default ceil(support / dx) with support = 2 h (the quintic Wendland
kernel) and h = h_over_dx dx; fluid blocks on the same lattice start dx/2 from every wall
surface. Particles carry ``kind`` (0 fluid, 1 wall); wall particles also ``wall_normal``
(into the tank) and their prescribed velocity in ``u``. Masses are rho dx^d with the
particle's initial density. Where gravity acts, the fluid starts from the hydrostatic
density rho = rho0 + rho0 |g| (H - y) / c0^2 of the linear EOS (no start-up transient from a
uniform density); walls start at rho0 (the wall state tool rebuilds them at every
evaluation). The last axis is "up" (y in 2-D, z in 3-D); in 3-D the tank and the dam break
are the 2-D set-up extruded over ``depth`` between side walls, the cavity is a cube.

References: S. Adami, X.Y. Hu, N.A. Adams, "A generalized wall boundary condition for smoothed
particle hydrodynamics", J. Comput. Phys. 231 (2012) 7057-7075 (tank, walls); S. Koshizuka,
Y. Oka, "Moving-particle semi-implicit method for fragmentation of incompressible fluid",
Nucl. Sci. Eng. 123 (1996) 421-434, and J.C. Martin, W.J. Moyce, Phil. Trans. R. Soc. A 244
(1952) 312-324 (dam break); U. Ghia, K.N. Ghia, C.T. Shin, J. Comput. Phys. 48 (1982)
387-411 (cavity).
"""
from __future__ import annotations

import numpy as np

from pipesph import Box, Case, Param, ParticleSet, at_least, positive

from .geometry import block, box_overlap_problem, default_layers, tank_walls
from .state import WALL_NORMAL

FLUID, WALL = 0, 1


class WallCase(Case):
    """A case whose particle set has walls: writes ``kind`` and ``wall_normal`` too."""

    writes = Case.writes + (WALL_NORMAL,)
    nx = Param(int, doc="fluid particles across the case's reference length",
               check=at_least(4))
    h_over_dx = Param(float, 2.0, doc="h / dx of the run (sets the default wall layers)",
                      check=positive)
    kernel_support = Param(float, 2.0, doc="kernel support radius in units of h",
                           check=positive)
    layers = Param(int, 0, doc="wall layers (0: ceil(support / dx), what the kernel needs)",
                   check=at_least(0))
    rho0 = Param(float, 1000.0, units="kg m-3", doc="reference density", check=positive)
    c0 = Param(float, units="m s-1", doc="speed of sound (hydrostatic start)", check=positive)
    gravity = Param(list, [], item_type=float, units="m s-2", doc="gravity vector")
    ndim_supported = (2, 3)

    # --- what a case defines -------------------------------------------------------------
    def reference_length(self) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def inner_box(self, ndim: int) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def fluid_boxes(self, ndim: int) -> list[tuple[np.ndarray, np.ndarray]]:  # pragma: no cover
        raise NotImplementedError

    open_top = True

    def wall_velocity(self, r_wall: np.ndarray, lo, hi) -> np.ndarray:
        """Prescribed velocity of each wall particle (N, d) [m s-1]: at rest by default."""
        return np.zeros_like(r_wall)

    # --- shared ----------------------------------------------------------------------------
    @property
    def dx(self) -> float:
        return self.reference_length() / self.nx

    def n_layers(self) -> int:
        need = default_layers(self.kernel_support * self.h_over_dx * self.dx, self.dx)
        return self.layers or need

    def validate(self):
        d = self.context.ndim if self.context is not None else 2
        if d not in self.ndim_supported:
            raise ValueError(f"this case supports dimension {self.ndim_supported}, got {d}")
        if self.gravity and len(self.gravity) != d:
            raise ValueError(f"key 'gravity': expected {d} components, got {len(self.gravity)}")
        need = default_layers(self.kernel_support * self.h_over_dx * self.dx, self.dx)
        if self.layers and self.layers < need:
            raise ValueError(f"key 'layers': {self.layers} wall layers cannot hold the kernel "
                             f"support ({self.kernel_support:g} h = "
                             f"{self.kernel_support * self.h_over_dx:g} dx); expected at least "
                             f"{need} (or 0 for that default)")
        lo, hi = self.inner_box(d)
        for f_lo, f_hi in self.fluid_boxes(d):
            problem = box_overlap_problem(f_lo, f_hi, lo, hi)
            if problem:
                raise ValueError(problem)
        for name, (b_lo, b_hi) in [("tank", (lo, hi)), *(("fluid", b) for b in
                                                           self.fluid_boxes(d))]:
            n = (np.asarray(b_hi) - np.asarray(b_lo)) / self.dx
            if np.any(np.abs(n - np.rint(n)) > 1e-6):
                raise ValueError(f"key 'nx': the {name} box {np.asarray(b_lo).tolist()}.."
                                 f"{np.asarray(b_hi).tolist()} is not a whole number of "
                                 f"spacings dx = {self.dx:g}; expected an nx that divides it")

    def geometry(self):
        d = self.context.ndim if self.context is not None else 2
        return self._box(d), self.dx

    def _box(self, ndim: int) -> Box:
        lo, hi = self.inner_box(ndim)
        pad = (self.n_layers() + 1) * self.dx
        top = hi + pad
        if self.open_top:  # room above the surface for splashes
            top[-1] = hi[-1] + max(pad, 0.5 * (hi[-1] - lo[-1]))
        return Box(lo=lo - pad, hi=top, periodic=np.zeros(ndim, dtype=bool))

    def hydrostatic_density(self, r: np.ndarray, surface: float) -> np.ndarray:
        """rho0 + rho0 |g| (surface - y) / c0^2 below the surface (rho0 without gravity)."""
        if not self.gravity:
            return np.full(len(r), self.rho0)
        g = float(np.linalg.norm(self.gravity))
        depth = np.maximum(surface - r[:, -1], 0.0)
        return self.rho0 + self.rho0 * g * depth / self.c0**2

    def fluid_surface(self, ndim: int) -> float:
        return max(float(hi[-1]) for _lo, hi in self.fluid_boxes(ndim))

    def generate(self, ndim: int) -> ParticleSet:
        dx = self.dx
        lo, hi = self.inner_box(ndim)
        fluid = np.concatenate([block(f_lo, f_hi, dx) for f_lo, f_hi in self.fluid_boxes(ndim)])
        walls, normals = tank_walls(lo, hi, dx, self.n_layers(), open_top=self.open_top)
        r = np.concatenate([fluid, walls])
        kind = np.concatenate([np.full(len(fluid), FLUID), np.full(len(walls), WALL)])
        u = np.zeros_like(r)
        u[kind == WALL] = self.wall_velocity(walls, lo, hi)
        rho = np.full(len(r), self.rho0)
        rho[kind == FLUID] = self.hydrostatic_density(fluid, self.fluid_surface(ndim))
        m = rho * dx**ndim
        normal = np.zeros_like(r)
        normal[kind == WALL] = normals
        ps = ParticleSet(r=r, u=u, rho=rho, m=m, dx=dx, box=self._box(ndim), rho0=self.rho0,
                         rho_dev=rho - self.rho0, kind=kind.astype(np.int32))
        self._normal = normal
        return ps

    def run(self, access):
        super().run(access)
        access["wall_normal"] = self._normal


def _extrude(lo2, hi2, ndim: int, depth: float):
    """A 2-D box (x, up) as the box of ``ndim`` dimensions: (x, [0, depth], up) in 3-D."""
    if ndim == 2:
        return np.asarray(lo2, float), np.asarray(hi2, float)
    return (np.array([lo2[0], 0.0, lo2[1]], float), np.array([hi2[0], depth, hi2[1]], float))


class HydrostaticTank(WallCase):
    """Water at rest in a tank (Adami et al. 2012, Sec. 6, as PySPH's hydrostatic_tank):
    inside width ``width``, height ``height``, water depth ``depth_water``; open top."""

    name = "case.hydrostatic_tank"
    width = Param(float, 2.0, units="m", doc="inside width of the tank", check=positive)
    height = Param(float, 1.0, units="m", doc="inside height of the tank", check=positive)
    depth_water = Param(float, 0.9, units="m", doc="water depth H", check=positive)
    depth = Param(float, 0.5, units="m", doc="extent along the second axis in 3-D",
                  check=positive)

    def reference_length(self):
        return self.width

    def inner_box(self, ndim):
        return _extrude((0.0, 0.0), (self.width, self.height), ndim, self.depth)

    def fluid_boxes(self, ndim):
        return [_extrude((0.0, 0.0), (self.width, self.depth_water), ndim, self.depth)]


class DamBreak(WallCase):
    """Dam break on a dry bed (Koshizuka & Oka 1996; PySPH's dam_break_2d): a column
    ``L`` wide and ``2L`` high against the left wall of a tank ``tank_length`` long and
    ``tank_height`` high, open top; nx particles across L."""

    name = "case.dam_break"
    L = Param(float, 1.0, units="m", doc="column width L", check=positive)
    column_height = Param(float, 2.0, doc="column height in units of L", check=positive)
    tank_length = Param(float, 4.0, doc="tank length in units of L", check=positive)
    tank_height = Param(float, 4.0, doc="tank height in units of L", check=positive)
    depth = Param(float, 0.5, doc="extent along the second axis in 3-D, in units of L",
                  check=positive)

    def reference_length(self):
        return self.L

    def inner_box(self, ndim):
        L = self.L
        return _extrude((0.0, 0.0), (self.tank_length * L, self.tank_height * L), ndim,
                        self.depth * L)

    def fluid_boxes(self, ndim):
        L = self.L
        return [_extrude((0.0, 0.0), (L, self.column_height * L), ndim, self.depth * L)]


class LidDrivenCavity(WallCase):
    """Lid-driven cavity (Ghia et al. 1982; PySPH's cavity): a closed square (a cube in 3-D)
    of side L, the wall particles above the top (y = L, z = L in 3-D) move at u = (U, 0[, 0])
    (the lid, fixed in place): with ``lid_corners = "resting"`` only those over the cavity
    (0 < x < L, and 0 < y < L in 3-D), with "moving" the corner blocks too. No gravity."""

    name = "case.lid_driven_cavity"
    open_top = False
    L = Param(float, 1.0, units="m", doc="side of the cavity", check=positive)
    U = Param(float, 1.0, units="m s-1", doc="lid speed", check=positive)
    lid_corners = Param(str, "moving", choices=("moving", "resting"),
                        doc="the wall particles above the side walls: moving with the lid "
                            "(one rigid lid) or at rest (the lid spans 0 < x < L only, as "
                            "Ghia et al.'s)")
    rho0 = Param(float, 1.0, units="kg m-3", doc="reference density", check=positive)

    def reference_length(self):
        return self.L

    def inner_box(self, ndim):
        return np.zeros(ndim), np.full(ndim, self.L)

    def fluid_boxes(self, ndim):
        return [(np.zeros(ndim), np.full(ndim, self.L))]

    def wall_velocity(self, r_wall, lo, hi):
        u = np.zeros_like(r_wall)
        lid = r_wall[:, -1] > hi[-1]
        if self.lid_corners == "resting":
            lid &= np.all((r_wall[:, :-1] > lo[:-1]) & (r_wall[:, :-1] < hi[:-1]), axis=1)
        u[lid, 0] = self.U
        return u

r"""Particle shifting (delta+-SPH: Sun, Colagrossi, Marrone & Zhang 2017) as pipesph tools.

Sun P.N., Colagrossi A., Marrone S., Zhang A.M. (2017), "The delta-plus-SPH model: simple
procedures for a further improvement of the SPH scheme", CMAME 315, 25-49, Eq. (24)-(26):

    delta r_i = -CFL Ma (2h)^2 sum_j [1 + R (W_ij / W(dx))^n] grad_i W_ij V_j,
    R = 0.2, n = 4, V_j = m_j / rho_j,

a Fickian shift (Lind et al. 2012, JCP 231, dr = -D grad C with C = sum_j V_j W_ij) plus the
tensile-instability correction R (W_ij / W(dx))^n that pushes apart pairs closer than dx.
CFL is the Courant number and Ma = U_max / c0; here both are the step's own numbers, with
the Courant number as the pipelines define it, CFL = c0 dt / dx, so
``CFL Ma (2h)^2 = 4 h^2 U_max dt / dx``: the shift scales with how far the fastest particle
moved in the step, times ``strength`` (1: as written).

Split over two tools so that the pair sum runs in the rates' neighbour loop (no second
pass): ``sum_j V_j grad_i W_ij`` is the ``grad_gamma`` the rates compute anyway, and
``term.shifting_repulsion`` adds ``T_i = sum_j (W_ij / W(dx))^n V_j grad_i W_ij``, so that
``S_i = grad_gamma_i + R T_i``. ``shifting.apply`` moves the particles at the end of the
step (after the update, the energy analysis and the energies; before the writers and the
checkpoint), from the sums of the step's last rate evaluation.

Free surface (Sun et al. 2017, Sec. 3.2: surface particles, their vicinity, the bulk), with
the Shepard sum gamma_i = sum_j V_j W_ij in place of their eigenvalue lambda_i (both ~1 in
the bulk, ~0.5-0.7 on a surface):

* gamma_i < ``gamma_splash``: a splash (too few neighbours for a normal): no shift;
* on the surface (gamma_i < ``gamma_surface``) or in its vicinity (within the kernel support
  of a particle that was on the surface at the previous step, found by the "min" term
  ``term.surface_proximity`` in the same neighbour loop): the normal part is removed with
  n_i = -grad_gamma_i / |grad_gamma_i|. ``normal = "fickian"`` (the default) removes it from
  the Fickian part only, (I - n_i n_i) F_i + T_i with F_i = -c grad_gamma_i and the tensile
  part T_i = -c R T_i acting in full; ``"none"`` (Sun et al.) removes it from the whole
  shift, ``"inward"`` only its outward part; ``"surface"`` (the modifier's default) is
  ``"fickian"`` with the tensile part's normal component removed on the surface row itself
  (gamma_i < ``gamma_surface``): the truncated tensile sum pushes an undisturbed surface row
  outward and, at R = 1, inflates a free body; ``"lind"`` is ``"none"`` plus Lind et al.
  (2012)'s surface correction, a surface particle keeping -c ``alpha`` (|grad_gamma_i| -
  beta) n_i, beta the |grad gamma| of an undisturbed lattice's surface row; ``"ops"``
  (Khayyer, Gotoh & Shimizu 2017, optimized particle shifting) removes the normal part of
  the whole shift in the band gamma_splash <= gamma_i < ``gamma_band`` and nowhere else (no
  vicinity): a clump near the surface (gamma > 1) shifts in full;
* elsewhere: the whole shift.

Why "fickian": near the surface grad_gamma is the surface's normal only while the particles
are spread; inside a clump it is the clump's own gradient, so removing "the normal part"
removes exactly the shift that would undo the clump. In the rotating square patch clumps
form at the arm tips, in tension (rho 0.81, gamma 1.5-1.9), and with Sun et al.'s
treatment the run diverged at t omega = 3.1; letting the tensile part act in full, it runs
to t omega = 4 with the energy kept to 2e-6 E_k(0) (docs/results.md of the repository). The
tensile part is a short-range repulsion of pairs closer than dx: it cannot push the
surface outward by more than the pair's deficit.

Without the vicinity the rows just inside the surface (gamma 0.93 at h/dx 2) would take
the whole Fickian shift, which points outward there (grad_gamma of the truncated kernel),
and pile onto the surface row: that is how the jets clumped in a first version.
Every shift is then capped at ``max_shift`` dx (an engineering bound, not from the paper).

Walls (particles of kind != 0) never shift, and are never a free surface (their own Shepard
sum is not the fluid's: the outermost wall layer has gamma ~ 0.5). A fluid particle within
the kernel support of wall particles is treated like a surface particle in the walls'
normal direction: with ``walls = "away"`` (the default) the part of its shift that points
into the walls is removed, as ``normal = "inward"`` does at a free surface; ``"along"``
removes the whole wall-normal part. The direction is n_w,i = sum over wall neighbours j of
V_j grad_i W_ij (``term.shifting_wall_normal``, in the same loop; zero away from walls).
"away" is one-sided: it carries fluid off a wall and never back, so in a closed box the
fluid's volume grows; confined flows set ``walls = "any"`` (the wall particles are in the
shift's sums, which keep the fluid at the lattice's distance from them) or ``"balanced"``
(the part into the walls removed only where |n_w| exceeds that of a particle at the
lattice's distance from a flat wall: nearer the wall than the lattice's first row).

Energy: by default the shift moves positions only; u, rho and m are not corrected. The
discrete energies E_k = sum m |u|^2 / 2 and E_c = sum m e(rho) do not depend on positions,
so the shift changes neither; the gravity energy E_p = -sum m g . r does, and with
``gravity`` given the tool books it. With ``correct = true`` u and rho are Taylor-corrected
to the new positions, phi_i += dr_i . grad phi_i (Lind et al. 2012; the gradients
sum_j (phi_j - phi_i) V_j grad_i W_ij come from ``term.shifting_gradients`` in the same
loop), which changes E_k and E_c. Every change is booked: ``dE_shift`` [J] per step (seen
from the next energy record on) and its running sum ``E_shift``, so from series.nc
E_total(t_n) - E_total(0) = E_shift(t_{n-1}) + the integral of the other deviation terms
(tests/test_shifting.py: 1e-14 E_k(0) with the energy-exact midpoint). The correction is off
by default: in the rotating patch it adds 18% of E_k(0) by t omega = 4 (shifts across the
rigid rotation's velocity gradient), with it off the energy stays within 2e-6.
"""
from __future__ import annotations

import warnings
from math import inf
from typing import NamedTuple

import numba
import numpy as np

import pipesph
from pipesph import Field, PairTerm, Param, Scalar, Tool, vector
from pipesph.engine.standard import resolve
from pipesph.tools.analysis import internal_energy_of_deviation, kinetic_energy

REPULSION = vector("shift_repulsion", units="m-1",
                   doc="sum_j (W_ij/W(dx))^n V_j grad_i W_ij (delta+-SPH shifting)")
SHIFT = vector("shift", units="m", doc="particle shift applied at the end of the step")
FLAG = Field("surface_flag", units="1",
             doc="1 for a free-surface particle at the last shift (gamma < gamma_surface)")
PROXIMITY = Field("surface_distance", units="m",
                  doc="distance to the nearest surface particle of the previous step (inf: none)")
SHIFT_MAX = Scalar("shift_max", units="1", doc="largest particle shift of the step over dx")
SHIFT_CAPPED = Scalar("shift_capped", units="1", dtype="int64",
                      doc="shifts capped at max_shift dx in the step")
DE_SHIFT = Scalar("dE_shift", units="J",
                  doc="energy added by this step's particle shift (in the next energy record)")
E_SHIFT = Scalar("E_shift", units="J", doc="energy added by the particle shifts so far")
WALL_NORMAL = vector("shift_wall_normal", units="m-1",
                     doc="sum over wall neighbours j (kind != 0) of V_j grad_i W_ij: points "
                         "into the walls (0 away from them)")
GRAD_RHO = vector("shift_grad_rho", units="kg m-4",
                  doc="sum_j (rho_j - rho_i) V_j grad_i W_ij (Taylor correction of the shift)")
GRAD_U = tuple(vector(f"shift_grad_u{c}", units="s-1",
                      doc=f"sum_j (u{c}_j - u{c}_i) V_j grad_i W_ij (Taylor correction)")
               for c in "xyz")


@numba.njit(cache=True)
def repulsion_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, w_dx_times_hd, ndim, power):
    # (W_ij / W(dx))^n V_j grad_i W_ij;  W(dx) = w_dx_times_hd / h^d. No pow() per pair for
    # the usual n = 4 (it would cost as much as the rest of the loop)
    hd = h * h if ndim == 2.0 else h * h * h
    ratio = w * hd / w_dx_times_hd
    if power == 4.0:
        q = ratio * ratio
        q = q * q
    else:
        q = ratio**power
    f = q * m[j] / rho[j] * gw
    return (f * dx, f * dy, f * dz)


class ShiftingRepulsion(PairTerm):
    """T_i = sum_j (W_ij / W(dx))^n V_j grad_i W_ij [m-1]: the tensile correction of the
    delta+-SPH shift, one more sum in the rates' neighbour loop."""

    name = "term.shifting_repulsion"
    #: j's share is the swapped call (V_i instead of V_j), as for grad_gamma
    pair_symmetry = "swap"
    pair = repulsion_pair
    reads = ("m", "rho")
    writes = (REPULSION,)
    power = Param(float, 4.0, doc="exponent n of (W_ij / W(dx))^n")
    kernel = Param(str, "wendland_quintic", doc="the pipeline's kernel (for W(dx))")
    h_over_dx = Param(float, 2.0, doc="the pipeline's h / dx (for W(dx))")

    def validate(self):
        try:
            self._kernel = self.context.registry.kernel(self.kernel)
        except KeyError as exc:
            raise ValueError(f"key 'kernel': {exc.args[0]}") from None
        if float(self._kernel.f(1.0 / self.h_over_dx)) <= 0.0:
            raise ValueError("key 'h_over_dx': W(dx) is 0 (dx outside the kernel support)")

    def constants(self):
        d = self.context.ndim
        # W(dx) h^d = norm * f(dx / h)
        return (self._kernel.norm(d) * float(self._kernel.f(1.0 / self.h_over_dx)), d,
                self.power)


@numba.njit(cache=True)
def surface_proximity_pair(i, j, dx, dy, dz, r, h, w, gw, surface_flag):
    # distance to j if j was a surface particle (0 for i itself), else no candidate
    return (r if surface_flag[j] > 0.0 else inf,)


class SurfaceProximity(PairTerm):
    """d_i = min over j inside the support with surface_flag_j = 1 of |r_ij| [m] (0 if i itself
    was on the surface; inf: no surface particle near). Flags of the previous step."""

    name = "term.surface_proximity"
    combine = "min"
    #: j's share is the swapped call (i's flag instead of j's)
    pair_symmetry = "swap"
    pair = surface_proximity_pair
    reads = (FLAG,)
    writes = (PROXIMITY,)


@numba.njit(cache=True)
def wall_normal_pair(i, j, dx, dy, dz, r, h, w, gw, kind, m, rho):
    # V_j grad_i W_ij for a wall neighbour j (grad_i W_ij points from i to j: into the wall)
    if kind[j] == 0:
        return (0.0, 0.0, 0.0)
    f = m[j] / rho[j] * gw
    return (f * dx, f * dy, f * dz)


class ShiftingWallNormal(PairTerm):
    """n_w,i = sum over wall neighbours j (kind != 0) of V_j grad_i W_ij [m-1]: the direction
    into the walls near particle i (zero farther than the kernel support from every wall),
    along which ``shifting.apply`` keeps the fluid from shifting into them."""

    name = "term.shifting_wall_normal"
    #: j's share is the swapped call (i's kind and volume instead of j's)
    pair_symmetry = "swap"
    pair = wall_normal_pair
    reads = ("kind", "m", "rho")
    writes = (WALL_NORMAL,)
    #: zero without walls: a run without them (jets, Taylor-Green) leaves the term out
    zero_without_kinds = ("wall",)


@numba.njit(cache=True)
def gradients_pair(i, j, dx, dy, dz, r, h, w, gw, u, rho_dev, m, rho, ndim):
    # (phi_j - phi_i) V_j grad_i W_ij for phi = rho (from rho_dev), u_x, u_y (, u_z)
    v = m[j] / rho[j] * gw
    d_rho = (rho_dev[j] - rho_dev[i]) * v
    d_u0 = (u[j, 0] - u[i, 0]) * v
    d_u1 = (u[j, 1] - u[i, 1]) * v
    d_u2 = (u[j, 2] - u[i, 2]) * v if ndim == 3.0 else 0.0
    return (d_rho * dx, d_rho * dy, d_rho * dz, d_u0 * dx, d_u0 * dy, d_u0 * dz,
            d_u1 * dx, d_u1 * dy, d_u1 * dz, d_u2 * dx, d_u2 * dy, d_u2 * dz)


class ShiftingGradients(PairTerm):
    """grad rho_i and grad u_i = sum_j (phi_j - phi_i) V_j grad_i W_ij [kg m-4, s-1]: the
    gradients of the Taylor correction phi(r + dr) = phi + dr . grad phi (Lind et al. 2012,
    Eq. 11) that ``shifting.apply`` makes with ``correct = true``. Outputs ``shift_grad_rho``
    and one vector ``shift_grad_u<c>`` (the gradient of u_c) per axis."""

    name = "term.shifting_gradients"
    #: j's share is the swapped call
    pair_symmetry = "swap"
    pair = gradients_pair
    reads = ("u", "rho_dev", "m", "rho")

    def outputs(self):
        return (GRAD_RHO, *GRAD_U[:self.context.ndim])

    def constants(self):
        return (float(self.context.ndim),)


class InitialSurfaceFlags(Tool):
    """surface_flag = 0 before the first rate evaluation (the flags then come from
    ``shifting.apply`` at the end of every step)."""

    name = "shifting.init_flags"
    writes = (FLAG,)

    def run(self, a):
        a["surface_flag"][:] = 0.0


def _half_lattice(kernel, h_over_dx: float, ndim: int, from_row: int):
    """Offsets (M, ndim) [dx] of the neighbours of a particle at the origin in a square
    (cubic) lattice filling the half-space from depth ``from_row`` down (depth = the last
    coordinate, counted positive; the origin itself left out), and their q = |r| / h."""
    h = float(h_over_dx)
    reach = int(np.ceil(float(kernel.support) * h)) + 1  # lattice rows within the support
    side = np.arange(-reach, reach + 1, dtype=np.float64)
    axes = [side] * (ndim - 1) + [np.arange(from_row, reach + 1, dtype=np.float64)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, ndim)
    grid = grid[np.any(grid != 0.0, axis=1)]
    return grid, np.sqrt((grid ** 2).sum(1)) / h


def lattice_surface_gradient(kernel, h_over_dx: float, ndim: int, from_row: int = 0) -> float:
    """|grad gamma| dx of a particle on the flat surface row of an undisturbed square (cubic)
    lattice filling the half-space below it, spacing dx, h = h_over_dx dx: the reference
    beta of ``normal = "lind"`` (dimensionless; divide by dx). With ``from_row = 1`` the
    lattice starts one row below the particle: |n_w| dx of a fluid particle at the lattice's
    distance from a flat wall (``walls = "balanced"``)."""
    h = float(h_over_dx)
    grid, q = _half_lattice(kernel, h, ndim, from_row)
    g = np.array([float(kernel.g(float(x))) for x in q])
    grad = kernel.norm(ndim) / h ** (ndim + 2) * (g[:, None] * grid).sum(0)  # V = dx^d = 1
    return float(np.sqrt((grad ** 2).sum()))


def lattice_row_shepard(kernel, h_over_dx: float, ndim: int, row: int = 0) -> float:
    """The Shepard factor gamma = sum_j V_j W_ij (the particle's own W(0) V included) of a
    particle in row ``row`` of an undisturbed square (cubic) lattice under a flat free
    surface (0: the surface row, 1: the next): 0.687 / 0.929 at h/dx 2 for the quintic
    Wendland kernel, 2-D (0.688 / 0.933 in 3-D)."""
    h = float(h_over_dx)
    _, q = _half_lattice(kernel, h, ndim, -int(row))
    w = sum(float(kernel.f(float(x))) for x in q) + float(kernel.f(0.0))
    return kernel.norm(ndim) / h ** ndim * w


# Serial on purpose: O(N) work of ~0.1 ms at N = 6,400, where waking numba's thread pool
# between the pipeline's other tools costs ~2 ms on a busy machine (measured).
@numba.njit(cache=True)
def max_speed(u):
    """max_i |u_i| [m s-1] of u (N, d), in float64."""
    n, d = u.shape
    top = 0.0
    for i in range(n):
        s = 0.0
        for a in range(d):
            s += float(u[i, a]) * float(u[i, a])
        top = max(top, s)
    return np.sqrt(top)


class SurfaceThresholdWarning(UserWarning):
    """``gamma_surface`` does not hold an undisturbed free-surface row at this h/dx."""


#: how far gamma_surface must lie above the surface row's gamma (a 4% compression)
SURFACE_MARGIN = 0.03


class ShiftOptions(NamedTuple):
    """The scalars of one step's shift (``shift_particles``); lengths in m, gradients in m-1.
    Floats in the run's precision (``a.real.type``)."""

    coefficient: float     #: c of shift_i = -c (grad_gamma_i + R repulsion_i) [m2]
    R: float               #: weight of the tensile correction
    gamma_splash: float    #: below: a splash, not shifted
    gamma_surface: float   #: below: a surface particle
    vicinity: float        #: proximity [m] below which a particle is near the surface
    keep_inward: bool      #: near the surface remove only the outward normal part
    fickian_only: bool     #: near the surface treat the Fickian part only
    tensile_surface: bool  #: with fickian_only: the tensile normal part off the surface row
    alpha: float           #: >= 0: Lind et al.'s surface correction's fraction (else -1)
    beta: float            #: the undisturbed lattice's surface-row |grad gamma| [m-1]
    gamma_band: float      #: >= 0: the OPS band's upper Shepard factor (else -1)
    wall_mode: int         #: 0 any, 1 away, 2 along, 3 balanced
    wall_reference: float  #: mode 3: |n_w| of a particle at dx from a flat wall [m-1]
    cap: float             #: cap of every shift [m]


WALL_MODES = {"any": 0, "away": 1, "along": 2, "balanced": 3}


@numba.njit(cache=True)
def shift_particles(r, grad_gamma, repulsion, gamma, proximity, wall_normal, shift, flag, o):
    """r += shift, shift_i = -o.coefficient (grad_gamma_i + o.R repulsion_i), surface-treated
    and capped at ``o.cap`` [m]; then flag_i = 1 where gamma_i < gamma_surface (for the next
    step). ``o`` is a ``ShiftOptions``. r, grad_gamma, repulsion, shift, wall_normal: (N, d),
    d = 2 or 3 (wall_normal is read only with o.wall_mode != 0); gamma, proximity, flag: (N,).
    On and near the surface (gamma < gamma_surface or proximity < vicinity [m]) the normal
    part is removed, or only its outward part when ``keep_inward``; with ``fickian_only``
    that of the Fickian part only (the tensile correction acts in full; with
    ``tensile_surface`` except on the surface itself, gamma < gamma_surface). With ``alpha``
    >= 0 (after the normal part of the whole shift is removed) a surface particle keeps the
    normal Fickian shift -coefficient alpha (|grad_gamma_i| - beta) along grad_gamma_i (Lind
    et al. 2012's surface correction, beta [m-1] the undisturbed lattice's |grad gamma| on
    its surface row); near-surface particles are treated as without. With ``gamma_band`` >=
    0 the normal part is removed where gamma < gamma_band instead (no vicinity: Khayyer et
    al. 2017's band). With wall_normal the direction into the walls n_w: ``wall_mode`` 1
    removes the part of the shift along n_w where it points into the walls, 2 the whole part
    along n_w, 3 the part into the walls only where |n_w| > ``wall_reference`` (nearer a
    wall than the lattice's first row), 0 nothing. Returns (number of capped shifts, largest
    shift [m])."""
    coefficient, R, gamma_splash, gamma_surface = o.coefficient, o.R, o.gamma_splash, \
        o.gamma_surface
    vicinity, keep_inward, fickian_only, cap = o.vicinity, o.keep_inward, o.fickian_only, o.cap
    alpha, beta, tensile_surface, gamma_band = o.alpha, o.beta, o.tensile_surface, o.gamma_band
    wall_mode, wall_reference = o.wall_mode, o.wall_reference
    n, d = r.shape
    capped = 0
    largest = 0.0
    for i in range(n):
        t0 = -coefficient * R * repulsion[i, 0]
        t1 = -coefficient * R * repulsion[i, 1]
        t2 = -coefficient * R * repulsion[i, 2] if d == 3 else 0.0
        s0 = -coefficient * grad_gamma[i, 0]
        s1 = -coefficient * grad_gamma[i, 1]
        s2 = -coefficient * grad_gamma[i, 2] if d == 3 else 0.0
        if not fickian_only:
            s0 += t0
            s1 += t1
            s2 += t2
        g = gamma[i]
        if g < gamma_splash:
            s0 = s1 = s2 = 0.0
        elif (g < gamma_band) if gamma_band >= 0.0 else (g < gamma_surface
                                                          or proximity[i] < vicinity):
            n0, n1 = grad_gamma[i, 0], grad_gamma[i, 1]
            n2 = grad_gamma[i, 2] if d == 3 else 0.0
            norm2 = n0 * n0 + n1 * n1 + n2 * n2
            sn = s0 * n0 + s1 * n1 + s2 * n2  # > 0: inward (grad_gamma points into the fluid)
            if norm2 > 0.0 and not (keep_inward and sn > 0.0):
                f = sn / norm2
                s0 -= f * n0
                s1 -= f * n1
                s2 -= f * n2
                if alpha >= 0.0 and g < gamma_surface:
                    norm = np.sqrt(norm2)
                    f = -coefficient * alpha * (norm - beta) / norm
                    s0 += f * n0
                    s1 += f * n1
                    s2 += f * n2
        if fickian_only and g >= gamma_splash:
            if tensile_surface and g < gamma_surface:  # no normal tensile shift on the surface
                n0, n1 = grad_gamma[i, 0], grad_gamma[i, 1]
                n2 = grad_gamma[i, 2] if d == 3 else 0.0
                norm2 = n0 * n0 + n1 * n1 + n2 * n2
                if norm2 > 0.0:
                    f = (t0 * n0 + t1 * n1 + t2 * n2) / norm2
                    t0 -= f * n0
                    t1 -= f * n1
                    t2 -= f * n2
            s0 += t0
            s1 += t1
            s2 += t2
        if wall_mode != 0:
            w0, w1 = wall_normal[i, 0], wall_normal[i, 1]
            w2 = wall_normal[i, 2] if d == 3 else 0.0
            wn2 = w0 * w0 + w1 * w1 + w2 * w2
            sw = s0 * w0 + s1 * w1 + s2 * w2  # > 0: into the walls
            if wn2 > 0.0 and ((sw > 0.0 and (wall_mode != 3 or wn2 > wall_reference ** 2))
                              or wall_mode == 2):
                f = sw / wn2
                s0 -= f * w0
                s1 -= f * w1
                s2 -= f * w2
        length2 = s0 * s0 + s1 * s1 + s2 * s2
        if length2 > cap * cap:
            scale = cap / np.sqrt(length2)
            s0 *= scale
            s1 *= scale
            s2 *= scale
            capped += 1
            length2 = cap * cap
        largest = max(largest, length2)
        shift[i, 0] = s0
        shift[i, 1] = s1
        r[i, 0] += s0
        r[i, 1] += s1
        if d == 3:
            shift[i, 2] = s2
            r[i, 2] += s2
        flag[i] = 1.0 if g < gamma_surface else 0.0
    return capped, np.sqrt(largest)


@numba.njit(cache=True)
def taylor_correct(shift, u, rho_dev, rho, rho0, grad_rho, grad_ux, grad_uy, grad_uz):
    """phi_i += shift_i . grad phi_i for rho (through rho_dev; rho = rho0 + rho_dev) and for
    every velocity component; shift, u, grad_*: (N, d), rho_dev, rho: (N,). grad_uz is read
    in 3-D only."""
    n, d = u.shape
    for i in range(n):
        s0 = shift[i, 0]
        s1 = shift[i, 1]
        s2 = shift[i, 2] if d == 3 else 0.0
        dr = s0 * grad_rho[i, 0] + s1 * grad_rho[i, 1]
        du0 = s0 * grad_ux[i, 0] + s1 * grad_ux[i, 1]
        du1 = s0 * grad_uy[i, 0] + s1 * grad_uy[i, 1]
        if d == 3:
            dr += s2 * grad_rho[i, 2]
            du0 += s2 * grad_ux[i, 2]
            du1 += s2 * grad_uy[i, 2]
            u[i, 2] += s0 * grad_uz[i, 0] + s1 * grad_uz[i, 1] + s2 * grad_uz[i, 2]
        u[i, 0] += du0
        u[i, 1] += du1
        rho_dev[i] += dr
        rho[i] = rho0 + rho_dev[i]


class ApplyShifting(Tool):
    """Move the particles by the delta+-SPH shift (module docstring: equations, free surface,
    energy). Place it at the end of the time step, after the energies and before the writers
    and the checkpoint (the modifier ``pipesph_shifting:shifting.toml`` does).

    Writes ``shift`` (m, per particle) and the series scalars ``shift_max`` (largest shift of
    the step over dx), ``shift_capped`` (how many were capped at ``max_shift`` dx),
    ``dE_shift`` (J: the energy this step's shift adds, seen from the next record on) and
    ``E_shift`` (J: their sum so far). With ``correct = true`` u and rho follow the shift to
    first order (``term.shifting_gradients`` must be in the group).
    """

    name = "shifting.apply"
    reduces_across_ranks = True
    #: wall particles never shift (the executor keeps their rows; their shift is zeroed)
    kinds = ("fluid",)
    strength = Param(float, 1.0, doc="multiplies Sun et al.'s CFL Ma (2h)^2 = 4 h^2 U_max dt / dx",
                     check=lambda v: None if v >= 0 else "a value >= 0")
    R = Param(float, 0.2, doc="weight R of the tensile correction",
              check=lambda v: None if v >= 0 else "a value >= 0")
    gamma_splash = Param(float, 0.3, doc="below: a splash (too few neighbours), not shifted",
                         check=lambda v: None if 0 <= v <= 1 else "a value in [0, 1]")
    gamma_surface = Param(float, 0.8, doc="below: a surface particle; it and the particles "
                                          "within its kernel support shift along the surface",
                          check=lambda v: None if 0 <= v <= 2 else "a value in [0, 2]")
    normal = Param(str, "fickian",
                   choices=("none", "inward", "fickian", "surface", "lind", "ops"),
                   doc="near the surface keep no normal shift (Sun et al. 2017), its inward "
                       "part (lets pairs squeezed normal to the surface separate), or remove "
                       "the normal part of the Fickian term only (the tensile correction "
                       "acts in full); \"surface\": as \"fickian\", and on the surface "
                       "itself (gamma < gamma_surface) the tensile part's normal component "
                       "is removed too; \"lind\": as \"none\", and a surface particle keeps "
                       "the fraction alpha of the normal Fickian shift's excess over the "
                       "undisturbed lattice's (Lind et al. 2012's surface correction); "
                       "\"ops\": the whole shift's normal part removed where gamma < "
                       "gamma_band, with no vicinity (Khayyer et al. 2017's optimized "
                       "shifting): a clump (gamma > gamma_band) shifts in full anywhere")
    gamma_band = Param(float, 0.95, doc="normal = \"ops\": the Shepard factor below which "
                                        "the normal part is removed (splashes excepted)",
                       check=lambda v: None if 0 < v <= 2 else "a value in (0, 2]")
    alpha = Param(float, 0.1, doc="normal = \"lind\": the fraction alpha of Lind et al.'s "
                                  "-D alpha (dC/dn - beta) n, beta from the lattice",
                  check=lambda v: None if v >= 0 else "a value >= 0")
    kernel = Param(str, "wendland_quintic", doc="the pipeline's kernel (normal = \"lind\": "
                                                "the lattice's beta)")
    h_over_dx = Param(float, 2.0, doc="the pipeline's h / dx (normal = \"lind\": beta)")
    max_shift = Param(float, 0.1, doc="cap of every shift, fraction of dx",
                      check=lambda v: None if 0 < v <= 0.5 else "a value in (0, 0.5]")
    walls = Param(str, "away", choices=("away", "along", "any", "balanced"),
                  doc="fluid within the kernel support of walls: remove the part of the "
                      "shift into the walls (\"away\"), the whole part normal to them "
                      "(\"along\"), or nothing (\"any\"); \"balanced\": the part into "
                      "the walls only where the particle is nearer a wall than the lattice's "
                      "first row (|n_w| above a flat wall's at that distance)")
    correct = Param(bool, False, doc="Taylor-correct u and rho to the shifted positions "
                                     "(Lind et al. 2012); the energy change is booked")
    c0 = Param(float, 0.0, units="m s-1", doc="the EOS's speed of sound (E_c of the correction)")
    p0 = Param(float, 0.0, units="Pa", doc="the EOS's background pressure (E_c)")
    gravity = Param(list, [], item_type=float, units="m s-2",
                    doc="the energies' gravity vector (the shift changes E_p = -sum m g . r)")

    def inputs(self):
        base = ("r", "u", "m", "gamma", "grad_gamma", REPULSION, PROXIMITY, "support", "dx",
                "dt", "h", "kind")
        if self.walls != "any":
            base += (WALL_NORMAL,)
        if self.correct:
            base += ("rho", "rho_dev", "rho0", GRAD_RHO, *GRAD_U[:self.context.ndim])
        return tuple(resolve(base, owner="shifting.apply"))

    def outputs(self):
        out = ("r", SHIFT, FLAG, SHIFT_MAX, SHIFT_CAPPED, DE_SHIFT, E_SHIFT)
        if self.correct:
            out += ("u", "rho", "rho_dev")
        return tuple(resolve(out, owner="shifting.apply"))

    def setup(self, state):
        state.scalars.setdefault("shift_max", 0.0)  # no shift before the first step
        state.scalars.setdefault("shift_capped", 0)
        state.scalars.setdefault("dE_shift", 0.0)
        state.scalars.setdefault("E_shift", 0.0)

    def validate(self):
        if not self.gamma_splash <= self.gamma_surface:
            raise ValueError("key 'gamma_surface': expected gamma_splash <= gamma_surface, got "
                             f"{self.gamma_splash} > {self.gamma_surface}")
        if self.correct and self.c0 <= 0.0:
            raise ValueError("key 'c0': correct = true books the energy of the corrected "
                             "density: expected the EOS's c0 > 0")
        if self.gravity and len(self.gravity) != self.context.ndim:
            raise ValueError(f"key 'gravity': expected {self.context.ndim} components, got "
                             f"{len(self.gravity)}")
        self._beta_dx = self._wall_reference_dx = 0.0
        try:
            kernel = self.context.registry.kernel(self.kernel)
        except KeyError as exc:
            raise ValueError(f"key 'kernel': {exc.args[0]}") from None
        self._warn_if_the_surface_row_is_not_surface(kernel)
        if self.normal == "lind":
            self._beta_dx = lattice_surface_gradient(kernel, self.h_over_dx, self.context.ndim)
        if self.walls == "balanced":
            self._wall_reference_dx = lattice_surface_gradient(
                kernel, self.h_over_dx, self.context.ndim, from_row=1)

    def _warn_if_the_surface_row_is_not_surface(self, kernel):
        """The surface class (gamma < gamma_surface) must hold an undisturbed lattice's
        surface row with some margin: at h/dx 2 the row has gamma 0.687, at h/dx 1.3 0.794
        and at 1.2 0.823, so the default 0.8 misclassifies a free surface there."""
        ndim = self.context.ndim
        surface = lattice_row_shepard(kernel, self.h_over_dx, ndim, 0)
        if self.gamma_surface >= surface + SURFACE_MARGIN:
            return
        second = lattice_row_shepard(kernel, self.h_over_dx, ndim, 1)
        warnings.warn(
            f"key 'gamma_surface' = {self.gamma_surface:g}: an undisturbed lattice's free-"
            f"surface row has gamma = {surface:.3f} at h/dx = {self.h_over_dx:g} "
            f"({self.kernel}, {ndim}-D), so its particles are not (or barely) surface "
            f"particles and the shift pushes a free surface outward; set shift_gamma_surface "
            f"between {surface + SURFACE_MARGIN:.2f} and {second:.2f} (the next row's gamma), "
            f"e.g. midway, {0.5 * (surface + second):.2f}", SurfaceThresholdWarning,
            stacklevel=2)

    def run(self, a):
        comm = a.comm
        u_max = comm.max(float(max_speed(a["u"])))
        dx = a["dx"]
        coefficient = self.strength * 4.0 * a["h"] ** 2 * u_max * a["dt"] / dx
        shift = a["shift"]
        real = a.real.type
        m = np.asarray(a["m"], dtype=np.float64)
        if self.correct:
            e_k_old = kinetic_energy(m, a["u"])
            e_old = internal_energy_of_deviation(a["rho_dev"], a["rho0"], self.c0, self.p0)
        options = ShiftOptions(
            coefficient=real(coefficient), R=real(self.R), gamma_splash=real(self.gamma_splash),
            gamma_surface=real(self.gamma_surface), vicinity=real(a["support"]),
            keep_inward=self.normal == "inward",
            fickian_only=self.normal in ("fickian", "surface"),
            tensile_surface=self.normal == "surface",
            alpha=real(self.alpha if self.normal == "lind" else -1.0),
            beta=real(self._beta_dx / dx),
            gamma_band=real(self.gamma_band if self.normal == "ops" else -1.0),
            wall_mode=WALL_MODES[self.walls], wall_reference=real(self._wall_reference_dx / dx),
            cap=real(self.max_shift * dx))
        wall_normal = a["shift_wall_normal"] if self.walls != "any" else shift  # unread if "any"
        capped, largest = shift_particles(a["r"], a["grad_gamma"], a["shift_repulsion"],
                                          a["gamma"], a["surface_distance"], wall_normal, shift,
                                          a["surface_flag"], options)
        walls = a["kind"] != 0
        if walls.any():  # walls do not shift (their r is restored by the executor) and are
            shift[walls] = 0.0  # no free surface (their own gamma is not the fluid's)
            a["surface_flag"][walls] = 0.0
        d_energy = 0.0
        if self.correct:
            grads = [a[v.name] for v in GRAD_U[:a.ndim]]
            taylor_correct(shift, a["u"], a["rho_dev"], a["rho"], real(a["rho0"]),
                           a["shift_grad_rho"], grads[0], grads[1], grads[-1])
            e_new = internal_energy_of_deviation(a["rho_dev"], a["rho0"], self.c0, self.p0)
            d_energy += kinetic_energy(m, a["u"]) - e_k_old + float(np.dot(m, e_new - e_old))
        if self.gravity:  # E_p = -sum m g . r
            d_energy -= float(np.dot(m, np.asarray(shift, np.float64) @ np.asarray(self.gravity)))
        d_energy, capped = comm.sum(d_energy, float(capped))
        a["shift_max"] = comm.max(float(largest)) / dx
        a["shift_capped"] = int(capped)
        a["dE_shift"] = d_energy
        a["E_shift"] = a.get("E_shift", 0.0) + d_energy


@pipesph.hookimpl
def pipesph_register_tools():
    return [ShiftingRepulsion, SurfaceProximity, ShiftingWallNormal, ShiftingGradients,
            InitialSurfaceFlags, ApplyShifting]

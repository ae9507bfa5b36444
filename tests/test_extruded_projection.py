"""The extruded Taylor-Green vortex is, term by term, a 2-D run with the projected kernel
(pipesph/physics/extruded_kernel.py, issue 25): on a lattice extruded along z every 3-D sum
is the 2-D sum of W_ext(rho) = dz sum_k W3(sqrt(rho^2 + (k dz)^2)). With the Morris
viscosity's eta2 = 0 (its regularisation is the one piece that sees |r| and not the kernel)
the 3-D run and the 2-D run with W_ext must agree to round-off at every record: positions,
velocities, densities, pressures, and the energies per unit depth. A check of the whole 3-D
path (the cell list with periodic z, every pair term, the scheme, the energy analysis)
against the 2-D one, exact rather than within a discretisation error."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import load_nc

from pipesph.api import run
from pipesph.physics import extruded_kernel
from pipesph.physics.kernels import WENDLAND_QUINTIC
from pipesph.testing import use_plugin

NX, NZ = 16, 8
COMMON = {"nx": NX, "h_over_dx": 1.9, "t_end": 1.0, "steps": 6, "output_every": 3}
pytestmark = pytest.mark.usefixtures("one_numba_thread")


def test_the_projected_kernel_is_the_3d_kernel_summed_over_the_planes():
    """W_ext(rho) = dz sum_k W3(sqrt(rho^2 + (k dz)^2)) and its gradient factor, from the
    kernel's own functions against the 3-D kernel summed over the planes in numpy."""
    h = 1.0
    dz = extruded_kernel.DZ_OVER_H * h
    rho = np.linspace(0.0, 2.1, 43) * h
    k = np.arange(-8, 9)[:, None]
    radius = np.sqrt(rho[None, :] ** 2 + (k * dz) ** 2)
    ext = extruded_kernel.WENDLAND_QUINTIC_EXTRUDED
    expected_w = dz * WENDLAND_QUINTIC.value(radius, h, 3).sum(axis=0)
    expected_g = dz * WENDLAND_QUINTIC.gradient_factor(radius, h, 3).sum(axis=0)
    np.testing.assert_allclose(ext.value(rho, h, 2), expected_w, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(ext.gradient_factor(rho, h, 2), expected_g, rtol=1e-13,
                               atol=1e-16)
    assert ext.value(np.array([2.0 * h]), h, 2)[0] == 0.0


def test_the_extruded_run_is_the_2d_run_with_the_projected_kernel(tmp_path):
    no_eta = tmp_path / "eta0.toml"
    no_eta.write_text('[pipeline]\ndescription = "Morris viscosity without eta"\n'
                      '[[edit]]\nop = "set"\ntarget = "viscosity"\nparams = { eta2 = 0.0 }\n')
    three = tmp_path / "three"
    run("pipesph:tgv_extruded.toml", {**COMMON, "nz": NZ}, out_dir=three,
        modifiers=[str(no_eta)])
    two = tmp_path / "two"
    with use_plugin(extruded_kernel, name="extruded_kernel"):
        run("pipesph:tgv_heun.toml", {**COMMON, "kernel": "wendland_quintic_extruded"},
            out_dir=two, modifiers=[str(no_eta)])
    p3, p2 = load_nc(three / "particles.nc"), load_nc(two / "particles.nc")
    s3, s2 = load_nc(three / "series.nc"), load_nc(two / "series.nc")
    assert p3.sizes["time"] == p2.sizes["time"] == 3
    np.testing.assert_array_equal(p3["time"].values, p2["time"].values)
    U0, c0, L = 1.0, 50.0, 2 * np.pi
    for name, scale in (("x", L), ("y", L), ("u", U0), ("v", U0), ("rho", U0 / c0),
                        ("p", U0 * c0), ("e_gradgamma", U0**2)):
        a3 = p3[name].values.reshape(-1, NX, NX, NZ)[..., 0]
        a2 = p2[name].values.reshape(-1, NX, NX)
        assert np.abs(a3 - a2).max() <= 1e-12 * scale, (name, np.abs(a3 - a2).max() / scale)
    assert np.abs(p2["u"].values[-1] - p2["u"].values[0]).max() > 1e-6  # the flow moved
    depth = NZ * L / NX
    for name in ("E_k", "E_c", "P_mu", "P_gradgamma", "R_gradgamma", "R_dt"):  # t*: NaN at t = 0
        per_depth, flat = s3[name].values / depth, s2[name].values
        np.testing.assert_array_equal(np.isnan(per_depth), np.isnan(flat))
        scale = np.nanmax(np.abs(flat))
        assert scale > 0.0 and np.nanmax(np.abs(per_depth - flat)) <= 1e-12 * scale, name

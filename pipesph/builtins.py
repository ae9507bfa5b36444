"""The built-in plugin: registers pipesph's own tools, kernels and cases through the hooks."""
from __future__ import annotations

from .engine.hookspecs import hookimpl
from .engine.tool import Sequence


@hookimpl
def pipesph_register_tools():
    from .parallel import tools as parallel
    from .physics import pair_terms
    from .tools import (
        analysis,
        control,
        density,
        diagnostics,
        eos,
        eos_discrete_gradient,
        interactions,
        neighbours,
        output,
        rates,
        safety,
        schemes,
        scratch,
        timestep,
    )

    return [
        Sequence, control.TimeLoop, control.AdvanceTime, control.Iterate, control.While, control.Every,
        neighbours.KernelSetup, neighbours.CellListSearch, interactions.InteractionGroup,
        pair_terms.Shepard, pair_terms.SummationDensity, pair_terms.NearestNeighbour, pair_terms.ShepardGradient, pair_terms.VelocityDivergence,
        pair_terms.PressureGradient, pair_terms.MorrisLaplacian, pair_terms.MonaghanClearyLaplacian,
        eos.LinearEOS, eos.TaitEOS, eos_discrete_gradient.LinearDiscreteGradientEOS, rates.WCSPHRates, timestep.CourantTimeStep,
        schemes.StoreStart, schemes.Update, schemes.EulerIncrements, schemes.HeunPredictor,
        schemes.HeunIncrements, schemes.MidpointGuess, schemes.MidpointStage,
        schemes.MidpointRelax, schemes.MidpointIncrements, schemes.RK4Stage, scratch.OnCopy,
        analysis.Energies, analysis.ExtendMidpoint, analysis.Balance,
        output.SeriesOutput, output.ParticleOutput, output.CheckpointOutput,
        output.VtkHdfOutput,
        density.DensityReinitialisation,
        safety.StateCheck, safety.EnergyCheck, diagnostics.MinPairDistance,
        # placed by pipesph.parallel.distribute in a distributed run, never in a file
        parallel.Decompose, parallel.Migrate, parallel.HaloSelect, parallel.HaloExchange,
    ]


@hookimpl
def pipesph_register_kernels():
    from .physics.kernels import BUILTIN_KERNELS

    return list(BUILTIN_KERNELS.values())


@hookimpl
def pipesph_register_cases():
    from .cases.jets import JetsImpact
    from .cases.taylor_green import TaylorGreen, TaylorGreen3D

    return [JetsImpact, TaylorGreen, TaylorGreen3D]

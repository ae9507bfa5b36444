"""Hooks of the walls plugin: its terms, tools and cases."""
from __future__ import annotations

import pipesph

from .booking import Penetration, WallBalance
from .cases import DamBreak, HydrostaticTank, LidDrivenCavity
from .channel import PoiseuilleChannel
from .motion import WallMotion
from .state import WallState
from .terms import WallExtrapolation, WallPower, WallVelocityDivergence, WallViscosityMorris


@pipesph.hookimpl
def pipesph_register_tools():
    return [WallExtrapolation, WallState, WallViscosityMorris, WallVelocityDivergence, WallPower,
            WallBalance, Penetration, WallMotion]


@pipesph.hookimpl
def pipesph_register_cases():
    return [HydrostaticTank, DamBreak, LidDrivenCavity, PoiseuilleChannel]

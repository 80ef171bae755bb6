"""The ``"sac"`` controller structure: the SAC law of :mod:`drive_emulator.control.sac`
plugged into the stepper as a per-sample structure.

The stepper calls ``step(r, y)`` once per servo sample with the total reference r (the
command u_m / ref_scale of the SAC law) and the measured theta_1; the returned u_p goes
through the drive's minor PD loop (``DriveConfig(minor_pd=True)``) to the torque, as in
Sec. 5.5. The parameter set is the flat ``SACParams`` set (``Gm_b<i>``, ``Gm_a<i>``,
``Gamma_P_<i>``, ``Gamma_I_<i>``, ``k_I0_<i>``, ``sigma_1``, ``sigma_2``, ``Gf_b<i>``,
``Gf_a<i>``, ``ref_scale``), validated whole by ``SACParams.from_dict``; its size
follows the orders of Gm and the PFC, ``param_names`` lists the paper's layout
(second-order Gm, third-order PFC). The adaptive loop is nonlinear: there is no
closed-loop pole check, and it always runs on the exact per-sample path.
"""
from __future__ import annotations

from typing import Mapping

from protocol.paramset import Structure as ParamStructure
from drive_emulator.control.base import Structure, register_structure
from drive_emulator.control.sac import SACLoop, SACParams

N_M, N_F = 2, 3   # the paper's orders: Gm of Eq. 49, PFC of Eq. 46

PARAM_NAMES: tuple[str, ...] = ParamStructure.SAC.param_names   # protocol.paramset


class SacController:
    """Adapter: the stepper's ``step(r, y)`` to ``SACLoop.step(y_p, command)``."""

    def __init__(self, loop: SACLoop) -> None:
        self.loop = loop

    def step(self, r: float, y: float) -> float:
        return self.loop.step(y, r)

    def reset(self) -> None:
        self.loop.reset()


def validate(params: Mapping[str, float], Ts: float) -> None:
    """The whole set through ``SACParams.from_dict`` (ConfigError / UnknownNameError)."""
    SACParams.from_dict(params)


def build(params: Mapping[str, float], Ts: float) -> SacController:
    return SacController(SACLoop.from_parameter_set(params, Ts))


STRUCTURE = Structure(name="sac", param_names=PARAM_NAMES, validate=validate, build=build,
                      kind="sample",
                      description="simple adaptive control with PFC (Tanemura-Chida)")
register_structure(STRUCTURE)

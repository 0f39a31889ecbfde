"""AHS-II two-mode eCVT kinematics and statics (paper eqs 5-14) and the inertia bookkeeping.

Sign convention (docs/architecture.md): speeds and torques positive in the engine's
rotation sense; ``T_mg1``/``T_mg2`` are the torques the machines apply to the gear
train, ``T_out`` the torque the train delivers at its output shaft (before the final
drive). With these, eqs 5-12 satisfy the lossless power balance

    T_e w_e + T_mg1 w_mg1 + T_mg2 w_mg2 = T_out w_out        (both modes)

Every function here is pure and works elementwise on floats or numpy arrays.

Members: engine on ring 1, MG1 on sun 1, MG2 on carrier 1 and sun 2, output on
carrier 2; ring 2 is grounded in mode 1 and tied to MG1 in mode 2 (this is the
arrangement eqs 5-12 and the inertia rows of eqs 15-16 describe).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from .config import TransmissionParams

F = TypeVar("F", float, np.ndarray)


def mode2_denominator(i1: float, i2: float) -> float:
    """``1 - i1 - i1 i2``, the common denominator of eqs 9-10."""
    return 1.0 - i1 - i1 * i2


def sync_ratio(i1: float, i2: float) -> float:
    """Engine-to-output speed ratio of the synchronous point (w_mg1 = 0 in both modes)."""
    return (1.0 - i1) * (1.0 + i2) / i2


def speed_coefficients(
    mode: int, i1: float, i2: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((a1, b1), (a2, b2))`` with ``w_mgj = aj w_e + bj w_out`` (eqs 5-6, 9-10)."""
    if mode == 1:
        return (1.0 / i1, -(1.0 - i1) * (1.0 + i2) / (i1 * i2)), (0.0, (1.0 + i2) / i2)
    if mode == 2:
        d = mode2_denominator(i1, i2)
        return (-i2 / d, (1.0 - i1) * (1.0 + i2) / d), (1.0 / d, -i1 * (1.0 + i2) / d)
    raise ValueError(f"mode {mode!r}: must be 1 or 2")


def torque_coefficients(
    mode: int, i1: float, i2: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((c1, d1), (c2, d2))`` with ``T_mgj = cj T_e + dj T_out`` (eqs 7-8, 11-12)."""
    if mode == 1:
        return (-i1, 0.0), (-(1.0 - i1), i2 / (1.0 + i2))
    if mode == 2:
        return (-i1, 1.0 / (1.0 + i2)), (-(1.0 - i1), i2 / (1.0 + i2))
    raise ValueError(f"mode {mode!r}: must be 1 or 2")


def mode1_speeds(w_e: F, w_out: F, i1: float, i2: float) -> tuple[F, F]:
    """Eqs (5)-(6): (w_mg1, w_mg2) in mode 1."""
    w1 = w_e / i1 - (1.0 - i1) * (1.0 + i2) / (i1 * i2) * w_out
    w2 = (1.0 + i2) / i2 * w_out
    return w1, w2


def mode1_torques(t_e: F, t_out: F, i1: float, i2: float) -> tuple[F, F]:
    """Eqs (7)-(8): (T_mg1, T_mg2) in mode 1."""
    return -i1 * t_e, -(1.0 - i1) * t_e + i2 / (1.0 + i2) * t_out


def mode2_speeds(w_e: F, w_out: F, i1: float, i2: float) -> tuple[F, F]:
    """Eqs (9)-(10): (w_mg1, w_mg2) in mode 2."""
    d = mode2_denominator(i1, i2)
    w1 = -i2 / d * w_e + (1.0 - i1) * (1.0 + i2) / d * w_out
    w2 = 1.0 / d * w_e - i1 * (1.0 + i2) / d * w_out
    return w1, w2


def mode2_torques(t_e: F, t_out: F, i1: float, i2: float) -> tuple[F, F]:
    """Eqs (11)-(12): (T_mg1, T_mg2) in mode 2."""
    return -i1 * t_e + t_out / (1.0 + i2), -(1.0 - i1) * t_e + i2 / (1.0 + i2) * t_out


def mg_speeds(mode: int, w_e: F, w_out: F, i1: float, i2: float) -> tuple[F, F]:
    """(w_mg1, w_mg2) for ``mode`` 1 or 2."""
    if mode == 1:
        return mode1_speeds(w_e, w_out, i1, i2)
    if mode == 2:
        return mode2_speeds(w_e, w_out, i1, i2)
    raise ValueError(f"mode {mode!r}: must be 1 or 2")


def mg_torques(mode: int, t_e: F, t_out: F, i1: float, i2: float) -> tuple[F, F]:
    """(T_mg1, T_mg2) for ``mode`` 1 or 2 (static, massless gear train)."""
    if mode == 1:
        return mode1_torques(t_e, t_out, i1, i2)
    if mode == 2:
        return mode2_torques(t_e, t_out, i1, i2)
    raise ValueError(f"mode {mode!r}: must be 1 or 2")


@dataclass(frozen=True)
class LumpedInertias:
    """Rotating inertia carried by each shaft in one mode (kg m^2)."""

    engine: float
    mg1: float
    mg2: float
    output: float


def lumped_inertias(p: TransmissionParams, mode: int) -> LumpedInertias:
    """Inertias of eqs 15-16 lumped onto the engine, MG1, MG2 and output shafts.

    Engine + ring 1; MG1 + sun 1 (+ ring 2 in mode 2, grounded and still in mode 1);
    MG2 + carrier 1 + sun 2; output = carrier 2 (planet pinions neglected).
    """
    if mode not in (1, 2):
        raise ValueError(f"mode {mode!r}: must be 1 or 2")
    mg1 = p.mg1_inertia_kgm2 + p.sun1_inertia_kgm2 + (p.ring2_inertia_kgm2 if mode == 2 else 0.0)
    return LumpedInertias(
        engine=p.engine_inertia_kgm2 + p.ring1_inertia_kgm2,
        mg1=mg1,
        mg2=p.mg2_inertia_kgm2 + p.carrier1_inertia_kgm2 + p.sun2_inertia_kgm2,
        output=p.carrier2_inertia_kgm2,
    )


def mg_torques_with_inertia(
    mode: int, t_e: F, t_out: F, dw_e: F, dw_mg1: F, dw_mg2: F, p: TransmissionParams
) -> tuple[F, F]:
    """Electromagnetic torques (T_mg1, T_mg2) including the torque that changes shaft speeds.

    The gear train is massless, its inertias lumped on the shafts; then eqs 7-12 hold
    between the *shaft* torques: the engine feeds ``T_e - I_E dw_e`` into the train and
    each machine must produce its train torque plus ``I_mgj dw_mgj``. The output
    shaft's inertia is part of the vehicle's equivalent mass (see ``plant.vehicle``),
    so ``t_out`` is the torque demanded at the output shaft.
    """
    inert = lumped_inertias(p, mode)
    t1, t2 = mg_torques(mode, t_e - inert.engine * dw_e, t_out, p.i1, p.i2)
    return t1 + inert.mg1 * dw_mg1, t2 + inert.mg2 * dw_mg2


def rotating_kinetic_energy_j(mode: int, w_e: F, w_out: F, p: TransmissionParams) -> F:
    """Kinetic energy of the engine, MG1 and MG2 shafts (output shaft: see the vehicle)."""
    inert = lumped_inertias(p, mode)
    w1, w2 = mg_speeds(mode, w_e, w_out, p.i1, p.i2)
    return 0.5 * (inert.engine * w_e * w_e + inert.mg1 * w1 * w1 + inert.mg2 * w2 * w2)


#: command/record mode numbers of the fixed gears FG1..FG4 (1 and 2 are the eCVT modes)
FIXED_GEAR_MODES: tuple[int, ...] = (3, 4, 5, 6)


@dataclass(frozen=True)
class FixedGear:
    """One fixed gear: every shaft speed is a fixed multiple of the output speed.

    ``engine_ratio`` = w_e / w_out, ``mg1_ratio`` / ``mg2_ratio`` = w_mgj / w_out (0: the
    machine is braked to the case and carries no torque). Static balance, with the
    clutches taking the reaction: ``engine_ratio T_e + mg1_ratio T_mg1 + mg2_ratio T_mg2 =
    T_out``. ``free`` is the machine that takes the machines' share first (``1`` or ``2``);
    ``base_mode`` the eCVT mode whose shaft inertia lumping applies and that the plant
    falls back to when the gear has to open (docs/model.md, "Fixed gears").
    """

    mode: int
    name: str
    base_mode: int
    engine_ratio: float
    mg1_ratio: float
    mg2_ratio: float
    free: int


def can_modes(mode: int) -> tuple[int, int]:
    """(ModeActual, GearActual) of a record/measured mode: a gear is sent as its base eCVT
    mode plus its number 1-4, an eCVT mode as itself and 0 (docs/can.md)."""
    if mode in FIXED_GEAR_MODES:
        return (1 if mode == 3 else 2), mode - 2
    return mode, 0


def fixed_gear(mode: int, i1: float, i2: float) -> FixedGear:
    """FG1..FG4 (modes 3..6) from the lever ratios and the clutch states.

    FG1: mode 1 + PG1 locked (w_e = w_mg1 = w_mg2, ring 2 grounded): (1+i2)/i2.
    FG2: both mode clutches (ring 2 grounded and tied to MG1, so w_mg1 = 0): the
    synchronous ratio (1-i1)(1+i2)/i2. FG3: mode 2 + PG1 locked: 1. FG4: mode 2 + MG2
    braked (w_mg2 = 0, w_e = i1 w_mg1, w_mg1 = (1+i2) w_out): i1(1+i2).
    """
    r2 = (1.0 + i2) / i2
    if mode == 3:
        return FixedGear(3, "FG1", 1, r2, r2, r2, 2)
    if mode == 4:
        return FixedGear(4, "FG2", 2, sync_ratio(i1, i2), 0.0, r2, 2)
    if mode == 5:
        return FixedGear(5, "FG3", 2, 1.0, 1.0, 1.0, 2)
    if mode == 6:
        return FixedGear(6, "FG4", 2, i1 * (1.0 + i2), 1.0 + i2, 0.0, 1)
    raise ValueError(f"mode {mode!r}: fixed gears are modes 3..6")


def fixed_gear_inertia(p: TransmissionParams, gear: FixedGear) -> float:
    """Inertia of the whole locked train reflected to the output shaft (kg m^2), output
    shaft itself excluded (it is in the vehicle's equivalent mass)."""
    inert = lumped_inertias(p, gear.base_mode)
    return (
        inert.engine * gear.engine_ratio**2
        + inert.mg1 * gear.mg1_ratio**2
        + inert.mg2 * gear.mg2_ratio**2
    )


def shift_energy_j(old: int, new: int, w_e: F, w_out: F, p: TransmissionParams) -> tuple[F, F]:
    """(clutch loss, machine supply) of a shift ``old`` -> ``new`` at (w_e, w_out), both >= 0.

    The oncoming clutch slips at the old mode's MG1 speed: 1 -> 2 it joins ring 2 (at rest)
    to the MG1 shaft, 2 -> 1 it holds ring 2 (turning with MG1) to the housing. Closing a
    slip dw between inertias J_a, J_b dissipates 1/2 J_eq dw^2, J_eq = J_a J_b / (J_a + J_b)
    (the housing: J_b infinite). The machines then move the shafts to the new mode's
    speeds: they supply the rise in rotating kinetic energy plus that loss; a drop larger
    than the loss is dissipated too (nothing is given back), so the supply is never < 0.
    """
    (a1, b1), _ = speed_coefficients(old, p.i1, p.i2)
    slip = a1 * w_e + b1 * w_out
    j_mg1 = p.mg1_inertia_kgm2 + p.sun1_inertia_kgm2
    j_r2 = p.ring2_inertia_kgm2
    j_eq = j_r2 * j_mg1 / (j_r2 + j_mg1) if new == 2 else j_r2 + j_mg1
    d_ke = rotating_kinetic_energy_j(new, w_e, w_out, p) - rotating_kinetic_energy_j(
        old, w_e, w_out, p
    )
    loss = np.maximum(0.5 * j_eq * slip * slip, -d_ke)
    return loss, d_ke + loss

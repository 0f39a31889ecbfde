"""Vehicle road load (eqs 1-4) and the backward step: speed trace -> output-shaft torque demand.

For step k (samples k, k+1 of the trace, period dt) the backward model uses the mean
speed ``v = (v_k + v_k+1) / 2`` and the acceleration ``a = (v_k+1 - v_k) / dt``, so that
the kinetic-energy change of the step is exactly ``m a v dt``. The tractive force is

    F = F_r + F_w + F_g + m_eq a
    F_r = f_r M g cos(alpha)    only while moving (v > 0)        (2)
    F_w = rho A_f C_D v^2 / 2                                      (3)
    F_g = M g sin(alpha),       alpha = atan(grade)                (4)
    m_eq = M + I_wheel / r^2 + I_C2 K_f^2 / r^2                    (17, plus the output shaft)

and the torque the transmission output must deliver (before the final drive) is
``T_out = F r / K_f`` at output speed ``w_out = v K_f / r``. A step at standstill
(both samples 0) demands nothing: the brakes hold the car, also on a grade.
All functions take floats or numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .config import PlantConfig, TransmissionParams, VehicleParams
from .cycles import Cycle
from .frozen import builder
from .lookup import FloatArray


def equivalent_mass_kg(vehicle: VehicleParams, transmission: TransmissionParams) -> float:
    """Translational mass plus the wheels' (eq 17) and the output shaft's rotating inertia."""
    r = vehicle.tire_radius_m
    kf = transmission.final_drive
    return (
        vehicle.mass_kg
        + vehicle.wheel_inertia_kgm2 / (r * r)
        + transmission.carrier2_inertia_kgm2 * kf * kf / (r * r)
    )


def aero_coefficient(vehicle: VehicleParams) -> float:
    """``rho A_f C_D / 2`` so that F_w = coefficient * v^2."""
    return 0.5 * vehicle.air_density_kgpm3 * vehicle.frontal_area_m2 * vehicle.drag_coeff


def road_load_n(
    v_mean_mps: ArrayLike, grade: ArrayLike, vehicle: VehicleParams
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(rolling, aerodynamic, grade) forces in N at mean speed ``v`` on ``grade`` (rise/run)."""
    v = np.asarray(v_mean_mps, dtype=float)
    alpha = np.arctan(np.asarray(grade, dtype=float))
    mg = vehicle.mass_kg * vehicle.gravity_mps2
    moving = v > 0.0
    f_r = np.where(moving, vehicle.rolling_coeff * mg * np.cos(alpha), 0.0)
    f_w = aero_coefficient(vehicle) * v * v
    f_g = np.where(moving, mg * np.sin(alpha), 0.0)
    return f_r, f_w, f_g


@dataclass(frozen=True, slots=True)
class StepLoad:
    """Scalar backward step result (forces in N, torque at the output shaft)."""

    v_mean_mps: float
    accel_mps2: float
    rolling_n: float
    aero_n: float
    grade_n: float
    inertial_n: float
    out_torque_nm: float
    out_speed_radps: float


_new_load = builder(StepLoad)


class VehicleModel:
    """Scalar fast path of the road-load model for the plant's step loop."""

    def __init__(self, vehicle: VehicleParams, transmission: TransmissionParams) -> None:
        self.params = vehicle
        self.m_eq_kg = equivalent_mass_kg(vehicle, transmission)
        self.k_aero = aero_coefficient(vehicle)
        self.mg = vehicle.mass_kg * vehicle.gravity_mps2
        self.f_r = vehicle.rolling_coeff
        self.r = vehicle.tire_radius_m
        self.kf = transmission.final_drive
        #: output shaft speed per vehicle speed, rad/s per m/s
        self.out_per_v = self.kf / self.r
        self._f_r_flat = self.f_r * self.mg * 1.0  # f_r * mg * cos(atan(0)), as step() has it

    def step(self, v0: float, v1: float, grade: float, dt: float) -> StepLoad:
        v = 0.5 * (v0 + v1)
        a = (v1 - v0) / dt
        if v > 0.0 and grade == 0.0:
            # the flat road of most cycles: atan(+-0) = +-0, cos = 1, sin(+-0) = +-0 exactly
            f_r = self._f_r_flat
            f_g = self.mg * grade
        elif v > 0.0:
            alpha = math.atan(grade)
            f_r = self.f_r * self.mg * math.cos(alpha)
            f_g = self.mg * math.sin(alpha)
        else:
            f_r = f_g = 0.0
        f_w = self.k_aero * v * v
        f_i = self.m_eq_kg * a
        f = f_r + f_w + f_g + f_i
        return _new_load(v, a, f_r, f_w, f_g, f_i, f * self.r / self.kf, v * self.out_per_v)

    def end_speed_for_force(self, v0: float, force_n: float, grade: float, dt: float) -> float:
        """End speed v1 >= 0 at which the tractive force ``force_n`` is exactly used up.

        Solves ``m (v1 - v0)/dt + k ((v0 + v1)/2)^2 + F_r + F_g = F`` for v1 (the root
        continuous in the force; rolling and grade taken as moving). Returns 0 if the
        car would stop within the step.
        """
        alpha = math.atan(grade)
        rest = self.f_r * self.mg * math.cos(alpha) + self.mg * math.sin(alpha) - force_n
        m_dt = self.m_eq_kg / dt
        qa = 0.25 * self.k_aero
        qb = m_dt + 0.5 * self.k_aero * v0
        qc = 0.25 * self.k_aero * v0 * v0 - m_dt * v0 + rest
        disc = qb * qb - 4.0 * qa * qc
        v1 = -qc / qb if qa == 0.0 else -2.0 * qc / (qb + math.sqrt(max(disc, 0.0)))
        return max(v1, 0.0)


@dataclass(frozen=True, eq=False)
class CycleDemand:
    """Vectorised backward demand of a whole cycle (one entry per step), following the trace."""

    v_mean_mps: FloatArray
    accel_mps2: FloatArray
    grade: FloatArray
    rolling_n: FloatArray
    aero_n: FloatArray
    grade_n: FloatArray
    inertial_n: FloatArray
    out_torque_nm: FloatArray
    out_speed_radps: FloatArray
    dt_s: float

    def road_load_energy_j(self) -> dict[str, float]:
        """Energy into rolling, aero and grade over the cycle (and their sum)."""
        ds = self.v_mean_mps * self.dt_s
        out = {
            "rolling_j": float(np.sum(self.rolling_n * ds)),
            "aero_j": float(np.sum(self.aero_n * ds)),
            "grade_j": float(np.sum(self.grade_n * ds)),
        }
        out["total_j"] = out["rolling_j"] + out["aero_j"] + out["grade_j"]
        return out


def cycle_demand(cycle: Cycle, config: PlantConfig) -> CycleDemand:
    """Output-shaft torque and speed demanded by every step of ``cycle`` (trace followed)."""
    veh, tr = config.vehicle, config.transmission
    v = cycle.speed_mps
    vm = 0.5 * (v[1:] + v[:-1])
    a = np.diff(v) / cycle.dt_s
    g = 0.5 * (cycle.grade[1:] + cycle.grade[:-1])
    f_r, f_w, f_g = road_load_n(vm, g, veh)
    f_i = equivalent_mass_kg(veh, tr) * a
    t_out = (f_r + f_w + f_g + f_i) * veh.tire_radius_m / tr.final_drive
    return CycleDemand(
        v_mean_mps=vm,
        accel_mps2=a,
        grade=g,
        rolling_n=f_r,
        aero_n=f_w,
        grade_n=f_g,
        inertial_n=f_i,
        out_torque_nm=t_out,
        out_speed_radps=vm * tr.final_drive / veh.tire_radius_m,
        dt_s=cycle.dt_s,
    )

"""Two-mode eCVT kinematics, paper eqs (5)-(12), on scalars or numpy arrays.

Speeds in rad/s, torques in Nm, all at the transmission (output shaft before the final
drive). MG torques are the torques the machines apply, positive in the engine's rotation
sense, so with no losses ``T_e w_e + T_MG1 w_MG1 + T_MG2 w_MG2 = T_out w_out`` in both modes.
``mode`` may be an int or an int array (1 or 2), broadcast against the other arguments.
"""

from __future__ import annotations

from typing import Any

import numpy as np

RPM_PER_RADPS = 30.0 / np.pi
RADPS_PER_RPM = np.pi / 30.0


def speeds_by_mode(w_e: Any, w_out: Any, i1: float, i2: float) -> tuple[Any, Any, Any, Any]:
    """(w_MG1, w_MG2) of mode 1, then of mode 2: plain arithmetic, so a scalar caller gets
    floats (no numpy call) and the same bits as :func:`mg_speeds`."""
    k = 1.0 - i1 - i1 * i2
    w1_m1 = w_e / i1 - (1.0 - i1) * (1.0 + i2) / (i1 * i2) * w_out
    w2_m1 = (1.0 + i2) / i2 * w_out
    w1_m2 = -i2 / k * w_e + (1.0 - i1) * (1.0 + i2) / k * w_out
    w2_m2 = w_e / k - i1 * (1.0 + i2) / k * w_out
    return w1_m1, w2_m1, w1_m2, w2_m2


def torques_by_mode(t_e: Any, t_out: Any, i1: float, i2: float) -> tuple[Any, Any, Any]:
    """T_MG1 of mode 1, T_MG1 of mode 2, and T_MG2 (the same in both), as
    :func:`speeds_by_mode`; :func:`mg_torques` adds 0.0 to T_MG2 (a -0.0 becomes +0.0)."""
    t1_m1 = -i1 * t_e + 0.0 * t_out
    t1_m2 = -i1 * t_e + t_out / (1.0 + i2)
    t2 = -(1.0 - i1) * t_e + i2 / (1.0 + i2) * t_out
    return t1_m1, t1_m2, t2


def mg_speeds(mode: Any, w_e: Any, w_out: Any, i1: float, i2: float) -> tuple[Any, Any]:
    """(w_MG1, w_MG2): eqs (5)-(6) in mode 1, eqs (9)-(10) in mode 2."""
    w1_m1, w2_m1, w1_m2, w2_m2 = speeds_by_mode(w_e, w_out, i1, i2)
    m2 = np.asarray(mode) == 2
    return np.where(m2, w1_m2, w1_m1), np.where(m2, w2_m2, w2_m1)


def mg_torques(mode: Any, t_e: Any, t_out: Any, i1: float, i2: float) -> tuple[Any, Any]:
    """(T_MG1, T_MG2): eqs (7)-(8) in mode 1, eqs (11)-(12) in mode 2."""
    t1_m1, t1_m2, t2 = torques_by_mode(t_e, t_out, i1, i2)
    m2 = np.asarray(mode) == 2
    return np.where(m2, t1_m2, t1_m1), t2 + 0.0 * m2


def mode_speeds(mode: int, w_e: Any, w_out: Any, i1: float, i2: float) -> tuple[Any, Any]:
    """:func:`mg_speeds` for one int ``mode``: only that mode's equations, written as in
    :func:`speeds_by_mode` (the same bits; w_MG2 of mode 1 stays a scalar, unbroadcast)."""
    if mode == 2:
        k = 1.0 - i1 - i1 * i2
        return (-i2 / k * w_e + (1.0 - i1) * (1.0 + i2) / k * w_out,
                w_e / k - i1 * (1.0 + i2) / k * w_out)
    return w_e / i1 - (1.0 - i1) * (1.0 + i2) / (i1 * i2) * w_out, (1.0 + i2) / i2 * w_out


def mode_torques(mode: int, t_e: Any, t_out: Any, i1: float, i2: float) -> tuple[Any, Any]:
    """:func:`mg_torques` for one int ``mode``, as :func:`mode_speeds`."""
    t1 = -i1 * t_e + (t_out / (1.0 + i2) if mode == 2 else 0.0 * t_out)
    return t1, -(1.0 - i1) * t_e + i2 / (1.0 + i2) * t_out + 0.0


def sync_ratio(i1: float, i2: float) -> float:
    """w_e / w_out at the synchronous point (w_MG1 = 0 in both modes)."""
    return (1.0 - i1) * (1.0 + i2) / i2

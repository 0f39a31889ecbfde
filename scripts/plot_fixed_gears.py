"""Engine speed against vehicle speed per mode: the two eCVT regions and the four fixed gears.

``python scripts/plot_fixed_gears.py [OUT.png]`` (default docs/fixed_gears.png) on the default
plant: an eCVT mode covers every engine speed whose MG speeds stay within the machines' speed
limit (and the engine's range); a fixed gear is one line, n_e = ratio * n_out.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from plant.config import RPM_TO_RADPS, PlantConfig  # noqa: E402
from plant.transmission import (  # noqa: E402
    FIXED_GEAR_MODES,
    fixed_gear,
    speed_coefficients,
    sync_ratio,
)


def main(out: Path) -> None:
    cfg = PlantConfig.default()
    tp, eng, mot = cfg.transmission, cfg.engine, cfg.motor
    opv = tp.final_drive / cfg.vehicle.tire_radius_m
    v_kph = np.linspace(0.0, 160.0, 321)
    n_out = v_kph / 3.6 * opv / RPM_TO_RADPS  # rpm
    n_e = np.linspace(0.0, eng.max_speed_rpm, 301)
    V, N = np.meshgrid(n_out, n_e)
    fig, ax = plt.subplots(figsize=(7.0, 4.6))
    for mode, color in ((1, "tab:blue"), (2, "tab:orange")):
        (a1, b1), (a2, b2) = speed_coefficients(mode, tp.i1, tp.i2)
        ok = (np.abs(a1 * N + b1 * V) <= mot.max_speed_rpm) & (
            np.abs(a2 * N + b2 * V) <= mot.max_speed_rpm) & (N >= eng.min_running_speed_rpm)
        ax.contourf(v_kph, n_e, ok.astype(float), levels=[0.5, 1.5], colors=[color], alpha=0.18)
        ax.plot([], [], color=color, alpha=0.4, lw=8, label=f"mode {mode} (eCVT): MGs within "
                f"{mot.max_speed_rpm:.0f} rpm")
    for m, style in zip(FIXED_GEAR_MODES, ("-", "--", "-.", ":"), strict=True):
        g = fixed_gear(m, tp.i1, tp.i2)
        n = g.engine_ratio * n_out
        inside = (n >= eng.min_running_speed_rpm) & (n <= eng.max_speed_rpm)
        ax.plot(v_kph[inside], n[inside], "k", ls=style, lw=1.8,
                label=f"{g.name} (mode {m}): n_e = {g.engine_ratio:.2f} n_out")
    r = sync_ratio(tp.i1, tp.i2)
    ax.axhline(eng.min_running_speed_rpm, color="grey", lw=0.8)
    ax.set_xlabel("vehicle speed (km/h)")
    ax.set_ylabel("engine speed (rpm)")
    ax.set_title(f"AHS-II modes, default plant (i1 {tp.i1}, i2 {tp.i2}, K_f {tp.final_drive}, "
                 f"sync ratio {r:.2f})", fontsize=9)
    ax.set_xlim(0, v_kph[-1])
    ax.set_ylim(0, eng.max_speed_rpm)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/fixed_gears.png"))

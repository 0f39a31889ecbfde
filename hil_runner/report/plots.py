"""The report's figures (PNG, matplotlib Agg), drawn from a run folder's saved time series.

One function per figure kind; each writes one PNG and returns a :class:`FigureInfo`
(file name, caption, and notes on anything that was missing). A kind that compares the
strategies draws every strategy the folder has for that cycle (two for ``paper``, one
for ``cycle``). Missing data never raises: the panel says what is missing.

Paper figures reproduced: 11-12 (engine operating points on the BSFC map), 13-14
(fuel rate), 15-18 (engine-on time by efficiency band).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.colors import BoundaryNorm  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from plant.components import EngineMap  # noqa: E402

from ..results.metrics import GASOLINE_LHV_J_PER_KG, LOW_EFF_THRESHOLD  # noqa: E402
from .data import RunData, RunFolder, cycle_label, strategy_label  # noqa: E402

STRATEGY_COLOR = {"rb": "tab:red", "ecms": "tab:blue"}
DEFAULT_DPI = 110
FIGSIZE_WIDE = (11.0, 6.2)
FIGSIZE_GRID = (11.0, 7.5)
#: BSFC contour levels, g/kWh (the SI95 map's best is ~245 g/kWh)
BSFC_LEVELS = (250, 260, 275, 300, 330, 370, 420, 500, 600, 800)
EFF_BAND_WIDTH = 0.02
MPS_TO_KPH = 3.6


@dataclass
class FigureInfo:
    filename: str
    title: str
    caption: str
    kind: str
    notes: list[str] = field(default_factory=list)


def _color(strategy: str) -> str:
    return STRATEGY_COLOR.get(strategy, "tab:gray")


def _placeholder(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=11,
            wrap=True, bbox={"boxstyle": "round", "fc": "#fff4e5", "ec": "#d08000"})
    ax.set_xticks([])
    ax.set_yticks([])


def _missing_text(run: RunData) -> str:
    return f"{run.title}:\n{run.ts_note or 'no time series'}"


def _save(fig: Figure, out_dir: Path, filename: str, dpi: int) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / filename, dpi=dpi, format="png")
    plt.close(fig)


def _incomplete_notes(runs: Sequence[RunData]) -> list[str]:
    return [f"{r.name} is incomplete ({r.steps_text()}): its curves stop early"
            for r in runs if not r.complete]


def _strategies(runs: Sequence[RunData], missing: Sequence[str]) -> str:
    """``rule-based (RB) vs ECMS``; a strategy that never ran is named as such."""
    parts = [strategy_label(r.strategy) for r in runs]
    parts += [f"{strategy_label(m)} (not run)" for m in missing]
    return " vs ".join(parts)


def _mark_stop(ax: Axes, run: RunData) -> None:
    """An incomplete run: a line where it stopped, and the x axis out to the full cycle."""
    if run.complete:
        return
    t = run.column("time_s")
    total = run.info.get("steps_total")
    if t is None or not t.size:
        return
    ax.axvline(float(t[-1]), color=_color(run.strategy), ls=":", lw=1.5,
               label=f"{strategy_label(run.strategy)} stopped ({run.steps_text()})")
    if isinstance(total, int | float) and total > 0:
        lo, hi = ax.get_xlim()
        ax.set_xlim(lo, max(hi, float(t[0]) + float(total) * run.dt_s))


def _bool(run: RunData, name: str) -> np.ndarray | None:
    c = run.column(name)
    return None if c is None else np.nan_to_num(c, nan=0.0) > 0.5


def _engine_points(run: RunData) -> tuple[np.ndarray, np.ndarray] | None:
    on = _bool(run, "engine_on")
    n = run.column("engine_speed_rpm")
    t = run.column("engine_torque_nm")
    if on is None or n is None or t is None:
        return None
    keep = on & np.isfinite(n) & np.isfinite(t)
    return n[keep], t[keep]


# ----------------------------------------------------------------- 1. engine operating points


def _bsfc_background(ax: Axes, engine: EngineMap | None, t_max: float, thr: float) -> None:
    if engine is None:
        return
    n = np.linspace(engine.speed_axis_rpm[0], engine.speed_axis_rpm[-1], 120)
    t = np.linspace(1.0, t_max, 120)
    nn, tt = np.meshgrid(n, t)
    bsfc = engine.bsfc_g_per_kwh(nn, tt)
    bsfc = np.where(tt <= engine.max_torque_nm(nn) * 1.0001, bsfc, np.nan)
    levels = [lv for lv in BSFC_LEVELS if np.nanmin(bsfc) < lv < np.nanmax(bsfc)]
    if len(levels) >= 2:
        bounds = [float(np.nanmin(bsfc))] + levels + [float(np.nanmax(bsfc))]
        ax.contourf(nn, tt, bsfc, levels=bounds, cmap="RdYlGn_r", alpha=0.30,
                    norm=BoundaryNorm(bounds, ncolors=256))
        cs = ax.contour(nn, tt, bsfc, levels=levels, colors="0.35", linewidths=0.7)
        ax.clabel(cs, fmt="%d", fontsize=7, inline=True)
    # the low-efficiency boundary: brake efficiency = threshold <=> BSFC = 3.6e6 / (LHV eta)
    lhv = float(getattr(engine, "lhv_j_per_kg", GASOLINE_LHV_J_PER_KG))
    b_thr = 3.6e9 / (lhv * thr)
    if np.nanmin(bsfc) < b_thr < np.nanmax(bsfc):
        ax.contour(nn, tt, bsfc, levels=[b_thr], colors="tab:purple", linewidths=1.3,
                   linestyles="--")
        ax.plot([], [], color="tab:purple", ls="--",
                label=f"efficiency {thr:.2f} ({b_thr:.0f} g/kWh)")
    if engine.min_running_speed_rpm > n[0]:
        ax.axvspan(float(n[0]), engine.min_running_speed_rpm, color="0.5", alpha=0.15, lw=0,
                   label=f"below min running speed ({engine.min_running_speed_rpm:.0f} rpm)")
    sp = engine.max_torque_speed_rpm
    ax.plot(sp, engine.max_torque_nm(sp), color="k", lw=2.0, label="max torque")


def plot_engine_points(cycle: str, runs: Sequence[RunData], folder: RunFolder, out_dir: Path,
                       dpi: int, missing: Sequence[str] = ()) -> FigureInfo:
    fname = f"engine_points_{cycle}.png"
    notes = _incomplete_notes(runs)
    engine = folder.engine
    if engine is None:
        notes.append(folder.engine_note or "no engine map: points drawn without the BSFC contours")
    fig, axes = plt.subplots(1, len(runs), figsize=FIGSIZE_WIDE, sharey=True, squeeze=False,
                             layout="constrained")
    t_top = float(np.max(engine.max_torque_curve_nm)) * 1.08 if engine is not None else 300.0
    for ax, run in zip(axes[0], runs, strict=True):
        pts = _engine_points(run)
        if pts is None:
            _placeholder(ax, _missing_text(run))
            notes.append(f"{run.name}: {run.ts_note or 'engine columns missing'}")
            continue
        thr = float(run.info.get("low_eff_threshold") or LOW_EFF_THRESHOLD)
        _bsfc_background(ax, engine, t_top, thr)
        n, t = pts
        if n.size:
            ax.scatter(n, t, s=6, color=_color(run.strategy), alpha=0.35, edgecolors="none",
                       label=f"{strategy_label(run.strategy)} ({n.size} engine-on steps)")
        else:
            ax.text(0.5, 0.5, "engine never on", transform=ax.transAxes, ha="center")
            notes.append(f"{run.name}: engine never on")
        ax.set_xlim(0.0 if engine is None else float(engine.speed_axis_rpm[0]),
                    6200.0 if engine is None else float(engine.speed_axis_rpm[-1]))
        ax.set_ylim(0.0, t_top)
        ax.set_title(run.title, fontsize=10)
        ax.set_xlabel("engine speed (rpm)")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8, markerscale=2.5)
    axes[0][0].set_ylabel("engine torque (Nm)")
    fig.suptitle(f"Engine operating points on the BSFC map (g/kWh) - {cycle_label(cycle)}, "
                 + _strategies(runs, missing))
    _save(fig, out_dir, fname, dpi)
    return FigureInfo(fname, f"Engine operating points, {cycle_label(cycle)}",
                      "Engine-on operating points of each strategy over the BSFC contours "
                      "(g/kWh) with the max-torque curve; dashed: the low-efficiency boundary "
                      "(paper Figs 11-12).", "engine_points", notes)


# ----------------------------------------------------------------------- 2. fuel rate


def plot_fuel_rate(cycle: str, runs: Sequence[RunData], out_dir: Path, dpi: int,
                   missing: Sequence[str] = ()) -> FigureInfo:
    fname = f"fuel_rate_{cycle}.png"
    notes = _incomplete_notes(runs)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=FIGSIZE_WIDE, sharex=True, layout="constrained",
                                  gridspec_kw={"height_ratios": [2, 1]})
    drawn = 0
    for run in runs:
        t, f = run.column("time_s"), run.column("fuel_rate_gps")
        if t is None or f is None:
            notes.append(f"{run.name}: {run.ts_note or 'fuel_rate_gps missing'}")
            continue
        lab = strategy_label(run.strategy) + ("" if run.complete else " (incomplete)")
        ax.plot(t, f, color=_color(run.strategy), lw=0.8, alpha=0.8, label=lab)
        g = run.column("fuel_g")
        cum = np.nancumsum(g) if g is not None else np.nancumsum(f) * run.dt_s
        ax2.plot(t, cum, color=_color(run.strategy), lw=1.5,
                 label=f"{lab}: {cum[-1]:.0f} g" if cum.size else lab)
        _mark_stop(ax, run)
        _mark_stop(ax2, run)
        drawn += 1
    if not drawn:
        _placeholder(ax, "no fuel-rate data:\n" + "\n".join(_missing_text(r) for r in runs))
    else:
        ax.legend(loc="upper right")
        ax2.legend(loc="upper left")
    ax.set_ylabel("fuel rate (g/s)")
    ax2.set_ylabel("cumulative fuel (g)")
    ax2.set_xlabel("time (s)")
    for a in (ax, ax2):
        a.grid(alpha=0.3)
    ax.set_title(f"Fuel rate - {cycle_label(cycle)}, " + _strategies(runs, missing))
    _save(fig, out_dir, fname, dpi)
    return FigureInfo(fname, f"Fuel rate, {cycle_label(cycle)}",
                      "Engine fuel rate over the cycle and the cumulative fuel burnt "
                      "(paper Figs 13-14).", "fuel_rate", notes)


# ------------------------------------------------------------ 3. efficiency bands


def plot_efficiency_bands(cycle: str, runs: Sequence[RunData], out_dir: Path,
                          dpi: int, missing: Sequence[str] = ()) -> FigureInfo:
    fname = f"efficiency_bands_{cycle}.png"
    notes = _incomplete_notes(runs)
    fig, ax = plt.subplots(figsize=FIGSIZE_WIDE, layout="constrained")
    edges = np.arange(0.0, 0.40 + 1e-9, EFF_BAND_WIDTH)
    width = EFF_BAND_WIDTH / (len(runs) + 0.5)
    thr = LOW_EFF_THRESHOLD
    drawn = 0
    for i, run in enumerate(runs):
        on, eff = _bool(run, "engine_on"), run.column("engine_efficiency")
        if on is None or eff is None:
            notes.append(f"{run.name}: {run.ts_note or 'engine_efficiency missing'}")
            continue
        thr = float(run.info.get("low_eff_threshold") or LOW_EFF_THRESHOLD)
        e = np.clip(np.nan_to_num(eff[on], nan=0.0), 0.0, edges[-1] - 1e-9)
        counts, _ = np.histogram(e, bins=edges)
        secs = counts * run.dt_s
        n_on = int(on.sum())
        low = float((e < thr).sum()) / n_on if n_on else 0.0
        lab = (f"{strategy_label(run.strategy)}: {n_on * run.dt_s:.0f} s engine-on, "
               f"{low * 100:.0f} % below {thr:.2f}" + ("" if run.complete else " (incomplete)"))
        centre = edges[:-1] + EFF_BAND_WIDTH / 2 + (i - (len(runs) - 1) / 2) * width
        ax.bar(centre, secs, width=width, color=_color(run.strategy), alpha=0.85, label=lab)
        if not n_on:
            notes.append(f"{run.name}: engine never on")
        drawn += 1
    ax.axvline(thr, color="tab:purple", ls="--", lw=1.5,
               label=f"low-efficiency threshold {thr:.2f}")
    ax.axvspan(0.0, thr, color="tab:purple", alpha=0.06)
    if not drawn:
        _placeholder(ax, "no engine-efficiency data:\n"
                     + "\n".join(_missing_text(r) for r in runs))
    ax.set_xlim(edges[0], edges[-1])
    ax.set_xticks(edges[::2])
    ax.set_xlabel(f"engine brake efficiency (band width {EFF_BAND_WIDTH:.2f})")
    ax.set_ylabel("engine-on time in band (s)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(loc="upper left")
    ax.set_title(f"Engine-on time by efficiency band - {cycle_label(cycle)}, "
                 + _strategies(runs, missing))
    _save(fig, out_dir, fname, dpi)
    return FigureInfo(fname, f"Engine-on time by efficiency band, {cycle_label(cycle)}",
                      "Engine running time per brake-efficiency band; left of the dashed line "
                      "is the low-efficiency region (paper Figs 15-18).", "efficiency_bands",
                      notes)


# ----------------------------------------------------------------------------- 4. SOC


def plot_soc(cycle: str, runs: Sequence[RunData], folder: RunFolder, out_dir: Path,
             dpi: int, missing: Sequence[str] = ()) -> FigureInfo:
    fname = f"soc_{cycle}.png"
    notes = _incomplete_notes(runs)
    lo, hi = folder.config.battery.soc_min, folder.config.battery.soc_max
    fig, ax = plt.subplots(figsize=FIGSIZE_WIDE, layout="constrained")
    ax.axhspan(lo, hi, color="tab:green", alpha=0.10, label=f"SOC window {lo:.1f}-{hi:.1f}")
    drawn = 0
    for run in runs:
        t, soc = run.column("time_s"), run.column("soc")
        if t is None or soc is None:
            notes.append(f"{run.name}: {run.ts_note or 'soc missing'}")
            continue
        s0 = run.info.get("soc_start")
        lab = strategy_label(run.strategy)
        if isinstance(s0, int | float) and soc.size:
            lab += f": {s0:.3f} -> {soc[-1]:.3f}"
        if not run.complete:
            lab += " (incomplete)"
        ax.plot(t, soc, color=_color(run.strategy), lw=1.4, label=lab)
        _mark_stop(ax, run)
        drawn += 1
    if not drawn:
        _placeholder(ax, "no SOC data:\n" + "\n".join(_missing_text(r) for r in runs))
    ax.set_ylim(min(lo - 0.05, ax.get_ylim()[0]), max(hi + 0.05, ax.get_ylim()[1]))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("battery SOC (-)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(f"Battery state of charge - {cycle_label(cycle)}, " + _strategies(runs, missing))
    _save(fig, out_dir, fname, dpi)
    return FigureInfo(fname, f"SOC, {cycle_label(cycle)}",
                      f"Battery SOC over the cycle; shaded: the {lo:.1f}-{hi:.1f} window.",
                      "soc", notes)


# ---------------------------------------------------------------------- 5. speed trace


def plot_speed(cycle: str, runs: Sequence[RunData], out_dir: Path, dpi: int,
               missing: Sequence[str] = ()) -> FigureInfo:
    fname = f"speed_{cycle}.png"
    notes = _incomplete_notes(runs)
    fig, axes = plt.subplots(len(runs), 1, figsize=FIGSIZE_GRID if len(runs) > 1 else FIGSIZE_WIDE,
                             sharex=True, squeeze=False, layout="constrained")
    for ax, run in zip(axes[:, 0], runs, strict=True):
        t, ref, v = run.column("time_s"), run.column("speed_ref_mps"), run.column("speed_mps")
        if t is None or ref is None or v is None:
            _placeholder(ax, _missing_text(run))
            notes.append(f"{run.name}: {run.ts_note or 'speed columns missing'}")
            continue
        miss = _bool(run, "trace_miss")
        n_miss = int(miss.sum()) if miss is not None else 0
        ax.plot(t, ref, color="k", lw=1.0, label="cycle (speed_ref)")
        ax.plot(t, v, color=_color(run.strategy), lw=1.0, ls="--", label="vehicle (speed)")
        if miss is not None and n_miss:
            ax.scatter(t[miss], v[miss], marker="x", color="tab:orange", s=18, zorder=3,
                       label=f"trace miss ({n_miss} steps)")
        ax.set_ylabel("speed (m/s)")
        sec = ax.secondary_yaxis("right", functions=(lambda x: x * MPS_TO_KPH,
                                                     lambda x: x / MPS_TO_KPH))
        sec.set_ylabel("km/h")
        _mark_stop(ax, run)
        ax.set_title(f"{run.title} - trace misses: {n_miss}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"Vehicle speed trace - {cycle_label(cycle)}, " + _strategies(runs, missing))
    _save(fig, out_dir, fname, dpi)
    return FigureInfo(fname, f"Speed trace, {cycle_label(cycle)}",
                      "Cycle speed vs achieved vehicle speed; crosses mark trace misses.",
                      "speed", notes)


# -------------------------------------------------------------------------- 6. timing


def _log_bins(values: np.ndarray, deadline: float) -> np.ndarray:
    lo = max(float(np.min(values)) * 0.8, 1e-3)
    hi = max(float(np.max(values)), deadline) * 1.25
    return np.geomspace(lo, hi, 60)


def plot_timing(run: RunData, out_dir: Path, dpi: int) -> FigureInfo:
    fname = f"timing_{run.name}.png"
    notes = _incomplete_notes([run])
    timing = run.info.get("timing") or {}
    deadline_ms = float(timing.get("deadline_ms") or 10.0)
    bus = timing.get("bus") or run.info.get("bus") or "?"
    fig, axes = plt.subplots(2, 2, figsize=FIGSIZE_GRID)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.075, top=0.9, hspace=0.38, wspace=0.2)
    t = run.column("time_s")
    series = (("exec_us", "controller execution time", "ms", 1e-3),
              ("rtt_ms", "round-trip time (state sent -> command received)", "ms", 1.0))
    for row, (col, what, unit, scale) in enumerate(series):
        hist_ax, ts_ax = axes[row, 0], axes[row, 1]
        c = run.column(col)
        vals = None if c is None else c * scale
        ok = None if vals is None else np.isfinite(vals) & (vals > 0)
        if vals is None or ok is None or t is None or not ok.any():
            if col == "rtt_ms" and bus == "offline":
                why = ("offline run: no round-trip time\n"
                       "(controller called in-process, no bus)")
            elif col == "rtt_ms" and run.ts is not None:
                why = f"no round-trip times recorded on bus '{bus}'"
            elif run.ts is None:
                why = run.ts_note or "no time series"
            else:
                why = f"no {col} values recorded"
            for a in (hist_ax, ts_ax):
                _placeholder(a, f"{what}:\n{why}")
            if not (col == "rtt_ms" and bus == "offline"):  # expected offline: caption says it
                notes.append(f"{what}: {why.splitlines()[0]}")
            continue
        v = vals[ok]
        over = int((v > deadline_ms).sum())
        # a step whose command never came has no round trip, but it missed its deadline
        held = run.column("command_held") if col == "rtt_ms" else None
        lost = np.zeros(len(t), dtype=bool) if held is None else held[: len(t)] > 0
        over_text = f"{over} over" + (f", {int(lost.sum())} never came" if lost.any() else "")
        counts, _, _ = hist_ax.hist(v, bins=_log_bins(v, deadline_ms), color="tab:blue", alpha=0.8,
                     label=f"{v.size} steps; p50 {np.percentile(v, 50):.3g}, "
                           f"p99 {np.percentile(v, 99):.3g}, max {v.max():.3g} {unit}")
        hist_ax.set_xscale("log")
        hist_ax.set_yscale("log")
        hist_ax.set_ylim(0.7, float(np.max(counts)) * 12.0)  # room for the legend
        hist_ax.axvline(deadline_ms, color="tab:red", ls="--", lw=1.5,
                        label=f"deadline {deadline_ms:g} ms ({over_text})")
        hist_ax.set_xlabel(f"{what.split(' (')[0]} ({unit}, log)")
        hist_ax.set_ylabel("steps (log)")
        hist_ax.legend(loc="upper right", fontsize=8)
        hist_ax.grid(alpha=0.3)
        ts_ax.plot(t[ok], v, lw=0.6, color="tab:blue")
        ts_ax.axhline(deadline_ms, color="tab:red", ls="--", lw=1.5)
        ts_ax.text(0.99, deadline_ms * 1.15, f"deadline {deadline_ms:g} ms ({over_text})",
                   transform=ts_ax.get_yaxis_transform(), ha="right", va="bottom",
                   color="tab:red", fontsize=8)
        if over:
            bad = v > deadline_ms
            ts_ax.scatter(t[ok][bad], v[bad], color="tab:red", s=14, marker="x", zorder=3)
        if lost.any():
            top = max(float(v.max()), deadline_ms) * 2.0
            ts_ax.scatter(t[lost], np.full(int(lost.sum()), top), color="tab:red", s=18,
                          marker="v", zorder=3, label="command never came (held)")
        _mark_stop(ts_ax, run)
        ts_ax.set_yscale("log")
        ts_ax.set_ylim(top=max(float(v.max()), deadline_ms) * 3.0)
        ts_ax.set_xlabel("time (s)")
        ts_ax.set_ylabel(f"{what.split(' (')[0]} ({unit}, log)")
        if not run.complete:
            ts_ax.legend(loc="lower right", fontsize=8)
        ts_ax.grid(alpha=0.3)
    axes[0, 0].set_title("execution time per step", fontsize=10)
    axes[0, 1].set_title("execution time over the run", fontsize=10)
    axes[1, 0].set_title("round-trip time per step", fontsize=10)
    axes[1, 1].set_title("round-trip time over the run", fontsize=10)
    mode = timing.get("mode", "?")
    fig.suptitle(f"Per-step timing - {run.title} (bus {bus}, {mode}, deadline {deadline_ms:g} ms)")
    _save(fig, out_dir, fname, dpi)
    rtt_text = ("offline run, so no round-trip time (controller called in-process)"
                if bus == "offline" else f"plant-side round-trip time on bus {bus}")
    return FigureInfo(fname, f"Timing, {run.title}",
                      f"Controller execution time per step (from its diagnostics frame) and "
                      f"{rtt_text}, with the {deadline_ms:g} ms deadline.", "timing", notes)


# ------------------------------------------------------------------------------- all


def make_figures(folder: RunFolder, out_dir: Path, dpi: int = DEFAULT_DPI,
                 workers: int | None = None) -> list[FigureInfo]:
    """Every figure of the report, written into ``out_dir``; in report order.

    The figures are independent, so they are drawn by up to ``workers`` forked processes
    (default: 2 when a CPU is idle, see :func:`figure_workers`); one worker, or no ``fork``
    here, draws them in turn. The PNGs are the same either way.
    """
    jobs: list[Callable[[], FigureInfo]] = []
    groups = folder.by_cycle()
    missing = {c: [s for cc, s in folder.missing_runs if cc == c] for c in groups}
    for cycle, runs in groups.items():
        jobs.append(partial(plot_engine_points, cycle, runs, folder, out_dir, dpi,
                            missing[cycle]))
    for cycle, runs in groups.items():
        jobs.append(partial(plot_fuel_rate, cycle, runs, out_dir, dpi, missing[cycle]))
    for cycle, runs in groups.items():
        jobs.append(partial(plot_efficiency_bands, cycle, runs, out_dir, dpi, missing[cycle]))
    for cycle, runs in groups.items():
        jobs.append(partial(plot_soc, cycle, runs, folder, out_dir, dpi, missing[cycle]))
    for cycle, runs in groups.items():
        jobs.append(partial(plot_speed, cycle, runs, out_dir, dpi, missing[cycle]))
    for runs in groups.values():
        for run in runs:
            jobs.append(partial(plot_timing, run, out_dir, dpi))
    return _draw_all(jobs, figure_workers() if workers is None else workers)


#: the machine the bench targets has 2 cores; more processes would only queue
MAX_FIGURE_WORKERS = 2


#: how long :func:`idle_cpus` watches the CPU counters (/proc/stat ticks at 100 Hz)
IDLE_WINDOW_S = 0.1


def figure_workers() -> int:
    """2 processes when a CPU is idle now, else 1: on a machine whose cores are all busy a
    second process only adds its start-up (measured: 14 paper figures 5.1 s in one process,
    6.1 s in two at load 4.5 on 2 cores). Without /proc/stat: the 1-minute load average."""
    cpus = os.cpu_count() or 1
    idle = idle_cpus()
    if idle is None:
        try:
            idle = cpus - os.getloadavg()[0]
        except OSError:
            return 1
    return min(MAX_FIGURE_WORKERS, cpus) if idle >= 0.9 else 1


def idle_cpus(window_s: float = IDLE_WINDOW_S) -> float | None:
    """How many CPUs were idle over the last ``window_s``; None without /proc/stat.

    Not the load average: at the end of a paper job its 1-minute mean still counts the
    job's own bus runs (runner and controller, about one core for over a minute), so it
    said "busy" on an idle machine and the figures were always drawn in one process."""
    try:
        idle0, total0 = _cpu_ticks()
        time.sleep(window_s)
        idle1, total1 = _cpu_ticks()
    except (OSError, ValueError, IndexError):
        return None
    if total1 <= total0:
        return None
    return (os.cpu_count() or 1) * (idle1 - idle0) / (total1 - total0)


def _cpu_ticks() -> tuple[int, int]:
    """(idle + iowait, all) ticks of every CPU since boot, from /proc/stat's first line."""
    with open("/proc/stat", encoding="ascii") as f:
        ticks = [int(x) for x in f.readline().split()[1:9]]
    return ticks[3] + ticks[4], sum(ticks)


_JOBS: list[Callable[[], FigureInfo]] = []  #: what the forked workers draw, by index


def _worker_signals() -> None:
    """A forked worker ends quietly when the pool is closed (SIGTERM) and leaves Ctrl-C to
    the parent: the handler ``hil-run paper`` installs (raise in the main thread) came with
    the fork and printed a traceback from each worker at every pool exit."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _draw_one(i: int) -> FigureInfo:
    return _JOBS[i]()


def _draw_all(jobs: list[Callable[[], FigureInfo]], workers: int) -> list[FigureInfo]:
    n = min(workers, os.cpu_count() or 1, len(jobs))
    if n <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [job() for job in jobs]
    global _JOBS
    _JOBS = jobs  # inherited by the forked workers: nothing but the index is pickled
    try:
        with multiprocessing.get_context("fork").Pool(n, initializer=_worker_signals) as pool:
            return pool.map(_draw_one, range(len(jobs)), chunksize=1)
    finally:
        _JOBS = []

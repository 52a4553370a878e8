"""Figures (matplotlib, imported lazily by the commands that plot).

Each figure is a `matplotlib.figure.Figure` of its own, drawn and saved without pyplot:
pyplot keeps global state (its figure registry, the current figure and axes) that every
thread shares, and the REST API draws plots in its request threads. A Figure saves a PNG
through the Agg canvas directly. (The time is matplotlib's either way: ~0.8-1.3 s for the
import and a campaign figure in a fresh process, with or without pyplot.)"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd


def numerical_study_figure(ts: pd.DataFrame, summary: dict[str, Any], path: Path) -> Path:
    """The report's figure: positions, DCA, LACA and accelerations over time."""
    from matplotlib.figure import Figure

    mu_g = summary["mu"] * 9.8
    t = ts["time_s"]
    fig = Figure(figsize=(8, 10), constrained_layout=True)
    axes = fig.subplots(4, 1, sharex=True)
    ax = axes[0]
    ax.plot(t, ts["xf_m"], label="ego x_f (front)")
    ax.plot(t, ts["xp_m"], label="leader x_p (rear)")
    ax.set_ylabel("x [m]")
    ax2 = ax.twinx()
    ax2.plot(t, ts["yf_m"], "--", color="tab:green", label="ego y_f")
    ax2.plot(t, ts["yp_m"], "--", color="tab:red", label="leader y_p")
    ax2.set_ylabel("y [m] (left +)")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="upper left", fontsize=8)
    ax.set_title(
        f"Numerical study ({summary['vehicle_model']}, mu = {summary['mu']:g}, "
        f"activation {summary['activation_rule']})"
    )

    ax = axes[1]
    ax.plot(t, ts["dca_mps2"], label="DCA (= ODCA)")
    ax.plot(t, ts["pdca_mps2"], label="PDCA")
    ax.axhline(mu_g, color="k", lw=0.8, ls=":", label="mu g")
    ax.set_ylabel("deceleration [m/s²]")
    ax.legend(loc="upper left", fontsize=8)

    ax = axes[2]
    ax.plot(t, ts["laca_right_mps2"], label="LACA right")
    ax.plot(t, ts["laca_left_mps2"], label="LACA left")
    for sign in (1, -1):
        ax.axhline(sign * mu_g, color="k", lw=0.8, ls=":")
    ax.set_ylabel("lateral accel. [m/s²]")
    ax.legend(loc="upper left", fontsize=8)

    ax = axes[3]
    ax.plot(t, ts["ax_mps2"], label="a_x ego")
    ax.plot(t, ts["ay_mps2"], label="a_y ego")
    ax.plot(t, ts["utilisation"], label="utilisation η [-]", color="tab:gray")
    ax.set_ylabel("accel. [m/s²]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="lower left", fontsize=8)

    for a in axes:
        if summary.get("activation_time_s") is not None:
            a.axvline(summary["activation_time_s"], color="tab:red", lw=1.0, alpha=0.7)
        if summary.get("pass_time_s") is not None:
            a.axvline(summary["pass_time_s"], color="tab:purple", lw=1.0, ls="--", alpha=0.7)
        a.grid(alpha=0.3)
    axes[0].text(
        0.99,
        0.02,
        "red: automatic activation, purple dashed: ego front passes leader rear",
        transform=axes[0].transAxes,
        ha="right",
        fontsize=7,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def campaign_figure(table: pd.DataFrame, path: Path, *, title: str) -> Path:
    """Collision rate and utilisation against penetration rate, one line per variant and mu.

    ``table`` is the campaign statistics (service.stats); the collision-rate panel shades the
    exact Poisson (Garwood) 95 % interval of the collisions per hazard.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), constrained_layout=True)
    ax1, ax2 = fig.subplots(1, 2)
    for (scenario, variant, mu), g in table.groupby(["scenario", "variant", "mu"], sort=True):
        g = g.sort_values("penetration_rate")
        x = 100.0 * g["penetration_rate"]
        label = f"{variant}, mu {mu:g}" + (
            f" ({scenario})" if table["scenario"].nunique() > 1 else ""
        )
        (line,) = ax1.plot(x, g["collision_rate"], marker="o", label=label)
        ax1.fill_between(
            x,
            g["collision_rate_ci_low"],
            g["collision_rate_ci_high"],
            color=line.get_color(),
            alpha=0.15,
        )
        ax2.plot(
            x, g["utilisation_mean"], marker="o", color=line.get_color(), label=f"{label} mean"
        )
        ax2.plot(x, g["utilisation_p95"], ls="--", color=line.get_color(), label=f"{label} p95")
    ax1.set_xlabel("penetration rate [%]")
    ax1.set_ylabel("collisions per hazard [-]")
    ax1.set_title("Collision rate (exact Poisson 95 % band)")
    ax1.set_ylim(bottom=0.0)
    ax2.set_xlabel("penetration rate [%]")
    ax2.set_ylabel("friction utilisation η [-]")
    ax2.set_title("Tyre utilisation of hazard responders")
    for a in (ax1, ax2):
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path

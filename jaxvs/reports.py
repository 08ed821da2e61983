"""Reports of the comparisons: plain-text tables and figures.

The simulation lives in [`jaxvs.sim.compare`][jaxvs.sim.compare] and
[`jaxvs.sim.robustness`][jaxvs.sim.robustness]; these functions only format and plot their
results (dicts of summaries), so a results file can be re-plotted without
running anything.
"""

from __future__ import annotations

import numpy as np

from ._io_util import atomic_savefig, new_figure

__all__ = ["format_comparison", "plot_comparison", "format_robustness", "plot_robustness"]


def format_comparison(result: dict) -> str:
    """A plain-text table: one block per scenario, one row per controller."""
    head = f"{'controller':<24}{'success':>9}{'settle [s]':>12}{'RMS pos [cm]':>14}{'RMS ang [deg]':>15}{'chatter':>10}{'peak |u|':>10}"
    lines = []
    for sname, rows in result.items():
        n = next(iter(rows.values()))["n_runs"]
        lines += [f"{sname} ({n} runs, same seeds for every controller)", head]
        for cname, r in rows.items():
            lines.append(f"{cname:<24}{r['success_rate']:>9.0%}{r['settling_time_worst']:>12.2f}{r['rms_position_cm']:>14.3f}"
                         f"{r['rms_angle_deg']:>15.3f}{r['chattering']:>10.3f}{r['peak_velocity']:>10.3f}")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def plot_comparison(result: dict, path):
    """Grouped bars: RMS position, RMS angle, chattering and success per scenario."""
    metrics = (("rms_position_cm", "RMS position [cm]"), ("rms_angle_deg", "RMS angle [deg]"),
               ("chattering", "chattering, sum TV(u)"), ("success_rate", "success rate"))
    scen = list(result)
    ctrls = list(next(iter(result.values())))
    fig, axes = new_figure(1, len(metrics), figsize=(4.0 * len(metrics), 3.8))
    width = 0.8 / len(ctrls)
    for ax, (key, label) in zip(axes, metrics):
        for j, c in enumerate(ctrls):
            vals = [result[s][c][key] for s in scen]
            ax.bar(np.arange(len(scen)) + j * width, vals, width, label=c)
        ax.set_xticks(np.arange(len(scen)) + 0.4 - width / 2)
        ax.set_xticklabels(scen)
        ax.set_title(label)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    out = atomic_savefig(fig, path, dpi=110)
    return out


def format_robustness(report: dict) -> str:
    """The robustness report ([`jaxvs.sim.robustness.robustness_report`][jaxvs.sim.robustness.robustness_report]) as a plain-text table."""
    names = list(next(iter(next(iter(report.values())).values())))
    head = f"{'fault':<18}{'level':<14}" + "".join(f"{n[:22]:>24}" for n in names)
    lines = ["success rate | RMS position [cm] | Lyapunov-violation fraction, per gains set", head]
    for fault, levels in report.items():
        for label, rows in levels.items():
            cells = "".join(f"{r['success_rate']:>6.0%} {r['rms_position_cm']:>7.2f} {r['lyapunov_violation']:>7.3f}  " for r in rows.values())
            lines.append(f"{fault:<18}{label:<14}" + cells)
    return "\n".join(lines) + "\n"


def plot_robustness(report: dict, path):
    """RMS position per fault level, one line per gains set (a PNG, written atomically)."""

    faults = list(report)
    cols = 3
    rows = int(np.ceil(len(faults) / cols))
    fig, axes = new_figure(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, fault in zip(axes.flat, faults):
        levels = list(report[fault])
        for name in next(iter(report[fault].values())):
            ax.plot(levels, [report[fault][lv][name]["rms_position_cm"] for lv in levels], "o-", label=name)
        ax.set_title(fault)
        ax.set_ylabel("RMS position [cm]")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(faults):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    out = atomic_savefig(fig, path, dpi=100)
    return out

"""The paper's Tables 2 and 3, and the same tables measured on a simulated run.

`jaxvs reproduce` prints these next to each other
([`reproduction_report`][jaxvs.paper.reproduction_report]); the definitions here are the ones the tests
and the report share.
"""

from __future__ import annotations

import numpy as np

from .sim import scenarios as S
from .sim.metrics import REPORT_SCALE

__all__ = ["PAPER_TABLE2", "PAPER_TABLE3", "TRACKED_TOLERANCE", "TRACKED_SMOOTHING", "TABLE3_HORIZON", "PEAK_WINDOW",
           "smoothed_error", "tracked_at", "table2_row", "table3", "reproduction_report"]

#: Table 2 of the paper (Exp. I, sign law): the relative pose before the
#: robot moves, real and estimated, and the final estimate [cm | deg].
PAPER_TABLE2 = {
    "initial_real": [9.0, 6.5, 28.0, -25.0, 0.0],
    "initial_estimated": [9.03, -6.59, 27.78, -23.91, 2.02],
    "final_estimated": [0.25, -0.24, 18.10, 1.00, 0.81],
}

#: Table 3 of the paper (Exp. II): when each move starts, when it is tracked [s], and how far it goes.
PAPER_TABLE3 = {
    "x": {"start": 6, "tracked": 10, "distance": "-6.0 cm"},
    "y": {"start": 10, "tracked": 14, "distance": "+6.0 cm"},
    "z": {"start": 16, "tracked": 19, "distance": "-5.0 cm"},
    "A": {"start": 19, "tracked": 24, "distance": "+16.89 & -27.75 deg"},
    "B": {"start": 25, "tracked": 30, "distance": "22 deg"},
}

#: A move counts as tracked once the smoothed true error is back inside this
#: band for good [cm, cm, cm, deg, deg].
TRACKED_TOLERANCE = (1.0, 1.0, 1.0, 2.0, 3.0)
#: The moving average the tracked time is decided on [s].
TRACKED_SMOOTHING = 0.5
#: How long after a move starts Table 3's tracked time is looked for [s].
TABLE3_HORIZON = 8.0
#: The window after a move's start its peak error is taken over [s].
PEAK_WINDOW = 5.0
_AXES = "xyzAB"


def smoothed_error(trace, dt: float) -> np.ndarray:
    """The true error (N, 5) in cm / deg, averaged over `TRACKED_SMOOTHING`."""
    e = np.asarray(trace.e_true, float) * REPORT_SCALE
    k = int(round(TRACKED_SMOOTHING / dt))
    return np.stack([np.convolve(e[:, i], np.ones(k) / k, mode="same") for i in range(5)], 1)


def tracked_at(smooth: np.ndarray, dt: float, axis: str, t0: float, horizon: float) -> float:
    """The time [s] after which ``smooth`` ([`smoothed_error`][jaxvs.paper.smoothed_error]) stays
    inside `TRACKED_TOLERANCE` on ``axis``, looked for from ``t0`` over
    ``horizon`` seconds (``t0`` when it never leaves the band)."""
    i = _AXES.index(axis)
    k0, k1 = int(t0 / dt), min(int((t0 + horizon) / dt), smooth.shape[0])
    outside = np.flatnonzero(np.abs(smooth[k0:k1, i]) > TRACKED_TOLERANCE[i])
    return float(t0 + (outside.max() + 1) * dt) if outside.size else float(t0)


def table3(trace, dt: float) -> dict:
    """Table 3 measured on an Exp. II trace: per axis the move's start [s],
    its displacement, when it is tracked [s] ([`tracked_at`][jaxvs.paper.tracked_at] over
    `TABLE3_HORIZON`) and the peak true error in the `PEAK_WINDOW`
    after the start [cm | deg]."""
    e = np.asarray(trace.e_true, float) * REPORT_SCALE
    smooth = smoothed_error(trace, dt)
    rows = {}
    for axis, t0, _, delta in S.EXP2_MOVES:
        i = _AXES.index(axis)
        unit = "cm" if i < 3 else "deg"
        d = delta * REPORT_SCALE[i]
        if axis in rows:
            rows[axis]["distance"] += f" & {d:+.2f} {unit}"
            continue
        tracked = tracked_at(smooth, dt, axis, t0, TABLE3_HORIZON)
        window = e[int(t0 / dt):min(int((t0 + PEAK_WINDOW) / dt), e.shape[0]), i]
        peak = float(window[np.argmax(np.abs(window))]) if window.size else 0.0
        rows[axis] = {"start": t0, "tracked": round(tracked, 2), "distance": f"{d:+.2f} {unit}",
                      "peak_error": round(peak, 2), "unit": unit}
    return rows


def table2_row(trace, metrics: dict, dt: float) -> dict:
    """Table 2 measured on an Exp. I trace: the relative pose before the
    robot moves (real and estimated), the final estimate (mean over the last
    0.5 s) [cm | deg], and the run's final error, settling and reaching times
    (from its ``metrics``, [`jaxvs.sim.run_metrics`][jaxvs.sim.metrics.run_metrics])."""
    k_final = int(round(0.5 / dt))

    def to_report(p, digits=2):
        return [round(float(v), digits) for v in np.asarray(p)[:5] * REPORT_SCALE]

    def rounded(v, digits):
        return [round(float(x), digits) for x in np.asarray(v)]

    return {"initial_real": to_report(trace.true_relative[0]), "initial_estimated": to_report(trace.est_pose[0]),
            "final_estimated": to_report(np.asarray(trace.est_pose[-k_final:]).mean(0)),
            "final_true_error": rounded(metrics["final_error"], 3), "settling_time_s": rounded(metrics["settling_time"], 2),
            "reaching_time_s": rounded(metrics["reaching_time"], 3)}


def reproduction_report(tables: dict, *, law: str, seed: int, other: str) -> list[str]:
    """The reproduction report's lines (Markdown): Table 2 and 3 next to the
    paper's, and the controller comparison when ``tables`` holds one.
    ``tables``: ``table2`` (per switch, [`table2_row`][jaxvs.paper.table2_row]), ``table3`` and
    ``table3_<other>`` ([`table3`][jaxvs.paper.table3] with the law ``law`` and ``other``)."""
    axes = ("x [cm]", "y [cm]", "z [cm]", "A [deg]", "B [deg]")
    report = [f"# jaxvs reproduction of the paper's experiments ({law} law, seed {seed})", "",
              "## Table 2 analog: Exp. I (regulation)", "",
              "| axis | paper initial real | ours | paper initial est. | ours (sign / sat) | paper final est. | ours (sign / sat) | our settling time sign / sat [s] |",
              "|---|---|---|---|---|---|---|---|"]
    t2 = tables["table2"]
    for i, a in enumerate(axes):
        report.append(
            f"| {a} | {PAPER_TABLE2['initial_real'][i]} | {t2['sat']['initial_real'][i]} | {PAPER_TABLE2['initial_estimated'][i]} | "
            f"{t2['sign']['initial_estimated'][i]} / {t2['sat']['initial_estimated'][i]} | {PAPER_TABLE2['final_estimated'][i]} | "
            f"{t2['sign']['final_estimated'][i]} / {t2['sat']['final_estimated'][i]} | {t2['sign']['settling_time_s'][i]} / {t2['sat']['settling_time_s'][i]} |"
        )
    report += [
        "",
        "The paper reports reaching in about 0.2 s and settling within 0.8 s. Rotation cannot close that fast",
        "with Table-1 gains: one shared beta (0.23 with sat) in m/s and rad/s caps the A rate at 0.23 rad/s",
        "(13 deg/s), so the 25 deg A move needs at least 1.9 s, and lambda = 1 makes the sliding phase slow",
        "(an error decays as exp(-t)).",
        "",
        "## Table 3 analog: Exp. II (tracking, sat gains)",
        "",
        f"| axis | movement starts [s] | displacement | paper: tracked at [s] | ours, {law}: peak error | tracked at [s] | ours, {other}: peak error | tracked at [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for axis, row in tables["table3"].items():
        alt = tables["table3_" + other][axis]
        report.append(f"| {axis} | {row['start']} | {row['distance']} | {PAPER_TABLE3[axis]['tracked']} | "
                      f"{row['peak_error']:+.2f} {row['unit']} | {row['tracked']} | {alt['peak_error']:+.2f} {alt['unit']} | {alt['tracked']} |")
    report += [
        "",
        "Tracked: the 0.5 s moving average of the true error is back within 1 cm / 2 deg (3 deg on B) for good.",
        "Peak error: the largest true relative error in the 5 s after the move starts (paper, Fig. 11a: about",
        "-6 cm on X). The hand moves take 0.12 s (x, y, z) and 0.3 s (A, B): faster than Table-1 gains can follow.",
        "",
    ]
    comparison = tables.get("comparison")
    if comparison:
        report += ["## SMC vs classical PBVS (same scenarios, same seeds)", "",
                   "| scenario | controller | success | settling, worst axis [s] | RMS position [cm] | RMS angle [deg] | chattering, sum TV(u) | peak abs(u) |",
                   "|---|---|---|---|---|---|---|---|"]
        for sname, rows in comparison.items():
            for cname, r in rows.items():
                report.append(f"| {sname} ({r['n_runs']} runs) | {cname} | {r['success_rate']:.0%} | {r['settling_time_worst']:.2f} | "
                              f"{r['rms_position_cm']:.3f} | {r['rms_angle_deg']:.3f} | {r['chattering']:.3f} | {r['peak_velocity']:.3f} |")
        report += ["", "Success: valid run with the final true error inside 0.5 cm / 1.5 deg (A) / 2 deg (B) on every axis;",
                   "settling time inf: some run never settled. PBVS: ViSP's v = -lambda(|e|_inf) e, no target-motion feedforward.", ""]
    return report

"""``jaxvs reproduce``: the paper's Exp. I and II with Table-1 gains, next to its tables."""

from __future__ import annotations

from pathlib import Path

from .._io_util import jsonable
from ..control import paper_gains
from ._common import PAPER_FRAME_RATE, load_typed, sim_config_of


# Table 2 and Table 3 of the paper, for the reproduction report.
PAPER_TABLE2 = {
    "initial_real": [9.0, 6.5, 28.0, -25.0, 0.0],
    "initial_estimated": [9.03, -6.59, 27.78, -23.91, 2.02],
    "final_estimated": [0.25, -0.24, 18.10, 1.00, 0.81],
}


PAPER_TABLE3 = {
    "x": {"start": 6, "tracked": 10, "distance": "-6.0 cm"},
    "y": {"start": 10, "tracked": 14, "distance": "+6.0 cm"},
    "z": {"start": 16, "tracked": 19, "distance": "-5.0 cm"},
    "A": {"start": 19, "tracked": 24, "distance": "+16.89 & -27.75 deg"},
    "B": {"start": 25, "tracked": 30, "distance": "22 deg"},
}


def table3(trace, dt):
    import numpy as np

    from ..sim import scenarios as S
    from ..sim.metrics import REPORT_SCALE

    e = np.asarray(trace.e_true) * REPORT_SCALE
    k = int(round(0.5 / dt))
    smooth = np.stack([np.convolve(e[:, i], np.ones(k) / k, mode="same") for i in range(5)], 1)
    tol = np.array([1.0, 1.0, 1.0, 2.0, 3.0])
    rows = {}
    for axis, t0, _, delta in S.EXP2_MOVES:
        i = "xyzAB".index(axis)
        k0, k1 = int(t0 / dt), min(int((t0 + 8.0) / dt), e.shape[0])
        outside = np.flatnonzero(np.abs(smooth[k0:k1, i]) > tol[i])
        tracked = t0 + (outside.max() + 1) * dt if outside.size else t0
        window = e[k0:min(int((t0 + 5.0) / dt), e.shape[0]), i]
        peak = float(window[np.argmax(np.abs(window))]) if window.size else 0.0
        unit = "cm" if i < 3 else "deg"
        d = delta * REPORT_SCALE[i]
        if axis in rows:
            rows[axis]["distance"] += f" & {d:+.2f} {unit}"
            continue
        rows[axis] = {"start": t0, "tracked": round(float(tracked), 2), "distance": f"{d:+.2f} {unit}",
                      "peak_error": round(peak, 2), "unit": unit}
    return rows


def cmd_reproduce(args) -> int:
    import jax
    import numpy as np

    from .. import plots
    from .._io_util import atomic_write_json, atomic_write_text
    from ..control import paper_gains
    from ..sim import rollout
    from ..sim import scenarios as S
    from ..sim.metrics import REPORT_SCALE, run_metrics

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run = jax.jit(rollout)
    dt = 1.0 / PAPER_FRAME_RATE
    tables = {"form": args.form, "table2": {}, "table3": None, "paper": {"table2": PAPER_TABLE2, "table3": PAPER_TABLE3}}
    report = [f"# jaxvs reproduction of the paper's experiments ({args.form} law, seed {args.seed})", ""]
    k_final = int(round(0.5 / dt))
    for switch in ("sign", "sat"):
        gains = paper_gains(switch)
        cfg = sim_config_of(switch, None, args.form, sensing=args.sensing, arm=args.arm)
        trace = run(gains, cfg, S.exp1(5.0), jax.random.key(args.seed))
        m = jax.device_get(run_metrics(trace, gains, dt, cfg.smc.surface_scale))
        true0 = np.asarray(trace.true_relative[0])
        est0 = np.asarray(trace.est_pose[0])
        est_final = np.asarray(trace.est_pose[-k_final:]).mean(0)
        def to_report(p, digits=2):
            return [round(float(v), digits) for v in np.asarray(p)[:5] * (REPORT_SCALE if len(np.asarray(p)) >= 5 else 1)]

        def rounded(v, digits):
            return [round(float(x), digits) for x in np.asarray(v)]

        tables["table2"][switch] = {
            "initial_real": to_report(true0), "initial_estimated": to_report(est0),
            "final_estimated": to_report(est_final), "final_true_error": rounded(m["final_error"], 3),
            "settling_time_s": rounded(m["settling_time"], 2),
            "reaching_time_s": rounded(m["reaching_time"], 3),
        }
        plots.plot_surface_control_vdot(trace, dt, out / f"exp1_{switch}_S_u_Vdot.png", eps=gains.eps, title=f"Exp. I, {args.form} {switch} law (Figs. {'5-7' if switch == 'sign' else '8-10'})")
        plots.plot_pose(trace, dt, out / f"exp1_{switch}_pose.png", desired=cfg.desired_pose, title=f"Exp. I, {switch}")
    gains = paper_gains("sat")
    cfg = sim_config_of("sat", None, args.form, sensing=args.sensing, arm=args.arm)
    exp2 = S.exp2(jax.random.key(args.seed))
    trace = run(gains, cfg, exp2, jax.random.key(args.seed))
    tables["table3"] = table3(trace, dt)
    other = "paper" if args.form != "paper" else "implicit"  # the paper's law on the paper's arm next to the default
    tables["table3_" + other] = table3(run(gains, sim_config_of("sat", None, other, sensing=args.sensing, arm=args.arm), exp2, jax.random.key(args.seed)), dt)
    plots.plot_pose(trace, dt, out / "exp2_pose.png", desired=cfg.desired_pose, title="Exp. II: estimated relative pose (Fig. 11)")
    plots.plot_surface_control_vdot(trace, dt, out / "exp2_S_u_Vdot.png", axes=("y", "B"), eps=gains.eps, title="Exp. II (Figs. 12-13)")
    atomic_write_json(out / "tables.json", jsonable(tables))
    axes = ("x [cm]", "y [cm]", "z [cm]", "A [deg]", "B [deg]")
    report += ["## Table 2 analog: Exp. I (regulation)", "", "| axis | paper initial real | ours | paper initial est. | ours (sign / sat) | paper final est. | ours (sign / sat) | our settling time sign / sat [s] |", "|---|---|---|---|---|---|---|---|"]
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
        f"| axis | movement starts [s] | displacement | paper: tracked at [s] | ours, {args.form}: peak error | tracked at [s] | ours, {other}: peak error | tracked at [s] |",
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
    # Controllers compared on the same seeds (SMC vs classical PBVS).
    from .. import reports
    from ..sim import compare as K

    if args.compare_runs == 0:
        atomic_write_text(out / "report.md", "\n".join(report) + "\n")
        print("\n".join(report))
        print(f"wrote {out}/tables.json, report.md and figures (no controller comparison: --compare-runs 0)")
        return 0
    smc = load_typed(args.params, "--params", "Gains") if args.params else None
    pbvs = load_typed(args.pbvs_params, "--pbvs-params", "PBVSGains") if args.pbvs_params else None
    n = args.compare_runs
    comparison = K.compare_controllers(K.default_controllers(smc, pbvs, law=args.form, sensing=args.sensing, arm=args.arm),
                                       K.default_scenarios(n, args.seed, exp2_runs=max(1, min(n, 4))))
    tables["comparison"] = comparison
    atomic_write_json(out / "tables.json", jsonable(tables))
    reports.plot_comparison(comparison, out / "comparison.png")
    report += ["## SMC vs classical PBVS (same scenarios, same seeds)", "",
               "| scenario | controller | success | settling, worst axis [s] | RMS position [cm] | RMS angle [deg] | chattering, sum TV(u) | peak abs(u) |",
               "|---|---|---|---|---|---|---|---|"]
    for sname, rows in comparison.items():
        for cname, r in rows.items():
            report.append(f"| {sname} ({r['n_runs']} runs) | {cname} | {r['success_rate']:.0%} | {r['settling_time_worst']:.2f} | "
                          f"{r['rms_position_cm']:.3f} | {r['rms_angle_deg']:.3f} | {r['chattering']:.3f} | {r['peak_velocity']:.3f} |")
    report += ["", "Success: valid run with the final true error inside 0.5 cm / 1.5 deg (A) / 2 deg (B) on every axis;",
               "settling time inf: some run never settled. PBVS: ViSP's v = -lambda(|e|_inf) e, no target-motion feedforward.", ""]
    atomic_write_text(out / "report.md", "\n".join(report) + "\n")
    print("\n".join(report))
    print(f"wrote {out}/tables.json, report.md and figures")
    return 0

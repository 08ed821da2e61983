"""Controllers compared on the same scenarios and the same noise seeds.

Every controller runs through :func:`jaxvs.sim.evaluate` on identical
(trajectory, key) batches, so differences come from the controller alone.
A run succeeds when it is valid (finite, not diverged, the target
measured in at least half the frames) and its final true
error is inside the settle tolerance on every axis.
"""

from __future__ import annotations


import jax
import numpy as np

from .closed_loop import SimConfig
from .metrics import MetricsConfig
from .monte_carlo import evaluate
from .scenarios import Trajectory

__all__ = ["compare_controllers", "format_comparison", "plot_comparison", "summarize", "COMPARISON_COLUMNS"]

COMPARISON_COLUMNS = ("success_rate", "settling_time_worst", "rms_position_cm", "rms_angle_deg", "chattering", "peak_velocity")


def summarize(res, metrics_config: MetricsConfig = MetricsConfig()) -> dict:
    """One gains set on one batch: success rate, worst-axis settling time, RMS
    position and angle, chattering, peak |u| (from an EvalResult)."""
    pr, valid = res.per_run, res.valid
    tol = np.asarray(metrics_config.settle_tolerance)
    final_ok = np.all(np.asarray(pr["final_error"]) <= tol, axis=-1)
    settle = np.asarray(pr["settling_time"], float)[valid]
    worst = np.max(settle, axis=-1) if settle.size else np.array([np.nan])
    rms = np.asarray(pr["rms_error"], float)[valid]
    return {
        "success_rate": float(np.mean(valid & final_ok)),
        # Mean over runs of the worst axis' settling time (inf if some run never settled).
        "settling_time_worst": float(np.mean(worst)),
        "settled_fraction": float(np.mean(np.isfinite(worst))),
        "rms_position_cm": float(np.mean(np.linalg.norm(rms[:, :3], axis=-1))) if rms.size else float("nan"),
        "rms_angle_deg": float(np.mean(np.linalg.norm(rms[:, 3:], axis=-1))) if rms.size else float("nan"),
        "chattering": float(np.mean(np.sum(np.asarray(pr["chattering"], float)[valid], -1))),
        "peak_velocity": float(np.mean(np.max(np.asarray(pr["peak_velocity"], float)[valid], -1))),
        "n_runs": int(valid.size),
        "n_valid": int(valid.sum()),
        "n_target_lost": int(res.aggregate.get("n_target_lost", 0)),
    }


def compare_controllers(controllers: dict, scenarios: dict, *, metrics_config: MetricsConfig = MetricsConfig()) -> dict:
    """Evaluate every controller on every scenario.

    controllers: name -> (params, SimConfig) with params Gains (controller
    "smc") or PBVSGains ("pbvs"); scenarios: name -> (Trajectory batch,
    keys). Returns {scenario: {controller: summary}} where summary has
    success_rate, settling_time_worst [s], settled_fraction,
    rms_position_cm (norm over x, y, z), rms_angle_deg (A, B),
    chattering (sum of TV(u) over axes), peak_velocity (max |u|, mean over runs).
    """
    if not controllers or not scenarios:
        raise ValueError("compare_controllers needs at least one controller and one scenario")
    for name, entry in controllers.items():
        if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[1], SimConfig)):
            raise ValueError(f"controllers[{name!r}] must be a (params, SimConfig) pair")
    for name, entry in scenarios.items():
        if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[0], Trajectory)):
            raise ValueError(f"scenarios[{name!r}] must be a (Trajectory, keys) pair")
    out = {}
    for sname, (trajs, keys) in scenarios.items():
        out[sname] = {}
        for cname, (params, cfg) in controllers.items():
            out[sname][cname] = summarize(evaluate(params, cfg, trajs, keys, metrics_config=metrics_config), metrics_config)
    return out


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
    from .._io_util import atomic_savefig, new_figure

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


def default_controllers(smc_tuned=None, pbvs_tuned=None, law: str = "implicit", sensing: str | None = None) -> dict:
    """Table-1 SMC, ViSP-like PBVS (constant 0.5, adaptive 4/0.4/30), and the
    tuned gains if given, each with its SimConfig (``sensing`` preset,
    default :data:`~jaxvs.sim.DEFAULT_SENSING`)."""
    from ..control import VISP_ADAPTIVE, VISP_CONSTANT, paper_gains
    from .closed_loop import DEFAULT_SENSING, default_sim_config

    sensing = sensing or DEFAULT_SENSING
    smc_cfg = default_sim_config(law=law, switch="sat", sensing=sensing)
    pbvs_cfg = default_sim_config(controller="pbvs", sensing=sensing)
    out = {"SMC (Table 1)": (paper_gains("sat"), smc_cfg)}
    if smc_tuned is not None:
        out["SMC (tuned)"] = (smc_tuned, smc_cfg)
    out["PBVS (0.5)"] = (VISP_CONSTANT, pbvs_cfg)
    out["PBVS (4/0.4/30)"] = (VISP_ADAPTIVE, pbvs_cfg)
    if pbvs_tuned is not None:
        out["PBVS (tuned)"] = (pbvs_tuned, pbvs_cfg)
    return out


def default_scenarios(runs: int = 16, seed: int = 0, *, exp1_duration: float = 5.0, exp2_duration: float = 35.0,
                      random_duration: float = 10.0, exp2_runs: int | None = None) -> dict:
    """Exp. I and Exp. II (hand tremor varies with the seed) and random smooth
    trajectories, each with its own keys (shared by every controller)."""
    from . import scenarios as S

    k1, k2, k3, k_tremor, k_traj = jax.random.split(jax.random.key(seed), 5)
    n2 = runs if exp2_runs is None else exp2_runs
    return {
        "exp1": (S.stack([S.exp1(exp1_duration)] * runs), jax.random.split(k1, runs)),
        "exp2": (S.stack([S.exp2(k, duration=exp2_duration) for k in jax.random.split(k_tremor, n2)]), jax.random.split(k2, n2)),
        "random": (S.random_smooth_batch(jax.random.split(k_traj, runs), int(round(random_duration * 30))),
                   jax.random.split(k3, runs)),
    }


__all__ += ["default_controllers", "default_scenarios"]

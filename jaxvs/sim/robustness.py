"""Robustness report: faults and model mismatch at increasing levels.

Every (fault, level) runs the same random smooth trajectories and noise
seeds through [`jaxvs.sim.evaluate`][jaxvs.sim.monte_carlo.evaluate]; only the fault changes. A run
succeeds when it is valid (finite, not diverged, the target measured
in at least half the frames) and its final true error is
inside the settle tolerance on every axis. The "fast_target" fault moves the
target beyond the Lyapunov bound phi on purpose (peak speed 0.8 x the given
multiple of phi), to show where the guarantees stop.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from ..robot import IKConfig
from . import scenarios as S
from .config import SimConfig
from .sensor import Faults
from .compare import summarize
from .metrics import MetricsConfig
from .monte_carlo import evaluate

__all__ = ["FAULT_LEVELS", "robustness_report"]

_DEG = np.pi / 180.0

#: fault -> (level label, what is changed) pairs; the first level is no fault.
FAULT_LEVELS = {
    "outliers": [("0%", dict(faults=Faults())), ("2%", dict(faults=Faults(outlier_prob=0.02))),
                 ("5%", dict(faults=Faults(outlier_prob=0.05))), ("10%", dict(faults=Faults(outlier_prob=0.10)))],
    "frame_drops": [("0%", dict(frame_drop_prob=0.0)), ("10%", dict(frame_drop_prob=0.1)), ("30%", dict(frame_drop_prob=0.3))],
    "occlusion_burst": [("0 frames", dict(faults=Faults())),
                        ("15 frames", dict(faults=Faults(occlusion_start=30, occlusion_length=15, occluded_markers=4))),
                        ("45 frames", dict(faults=Faults(occlusion_start=30, occlusion_length=45, occluded_markers=4)))],
    "one_marker_hidden": [("no", dict(faults=Faults())),
                          ("from 1 s", dict(faults=Faults(occlusion_start=30, occlusion_length=10**6, occluded_markers=1)))],
    "latency": [("0 frames", dict(latency=0)), ("1 frame", dict(latency=1)), ("3 frames", dict(latency=3))],
    "focal_error": [("0%", dict(faults=Faults())), ("2%", dict(faults=Faults(focal_error=0.02))),
                    ("5%", dict(faults=Faults(focal_error=0.05)))],
    "mount_error": [("0", dict(faults=Faults())),
                    ("2 mm, 1 deg", dict(faults=Faults(mount_error=np.array([0.002, 0.002, 0, 1 * _DEG, 0, 0], np.float32)))),
                    ("5 mm, 3 deg", dict(faults=Faults(mount_error=np.array([0.005, 0.005, 0, 3 * _DEG, 0, 0], np.float32))))],
    "joint_speed": [("100%", dict(ik=IKConfig())), ("50%", dict(ik=IKConfig(speed_limit_scale=0.5))),
                    ("25%", dict(ik=IKConfig(speed_limit_scale=0.25)))],
    "fast_target": [("0.8 phi", dict(target_speed=1.0)), ("1.6 phi", dict(target_speed=2.0)), ("3.2 phi", dict(target_speed=4.0))],
}


def _summary(res, metrics_config):
    # The comparison's per-run summary, plus the Lyapunov-violation fraction.
    out = summarize(res, metrics_config)
    lyap = np.asarray(res.per_run["lyapunov_violation"], float)[res.valid]
    out["lyapunov_violation"] = float(np.nanmean(lyap)) if lyap.size and not np.all(np.isnan(lyap)) else float("nan")
    return out


def robustness_report(gains: dict, base_config: SimConfig, *, runs: int = 16, duration: float = 5.0, seed: int = 0,
                      faults=None, metrics_config: MetricsConfig = MetricsConfig(), progress: bool = True) -> dict:
    """{fault: {level: {gains name: summary}}} for the gains sets ``gains``
    (name -> Gains) over ``faults`` (default every entry of FAULT_LEVELS)."""
    from ..progress import progress_bar as tqdm

    faults = list(FAULT_LEVELS) if faults is None else list(faults)
    unknown = [f for f in faults if f not in FAULT_LEVELS]
    if unknown:
        raise ValueError(f"unknown faults {unknown}; choose from {list(FAULT_LEVELS)}")
    if not gains:
        raise ValueError("robustness_report needs at least one gains set")
    n = int(round(duration / base_config.dt))
    k_traj, k_noise = jax.random.split(jax.random.key(seed))
    traj_keys = jax.random.split(k_traj, runs)
    keys = jax.random.split(k_noise, runs)
    trajs = {}

    def trajectories(speed):
        if speed not in trajs:
            # The same waypoints reached `speed` times faster (segments of 2 s / speed,
            # step limit scaled alike): peak target speed up to 0.8 * speed * phi.
            trajs[speed] = S.random_smooth_batch(traj_keys, n, phi=0.1 * speed, segment=2.0 / speed)
        return trajs[speed]

    out = {}
    todo = [(f, label, change) for f in faults for label, change in FAULT_LEVELS[f]]
    bar = tqdm(todo, disable=not progress, desc="robustness", unit="level")
    for fault, label, change in bar:
        change = dict(change)
        speed = change.pop("target_speed", 1.0)
        cfg = dataclasses.replace(base_config, **change)
        out.setdefault(fault, {})[label] = {
            name: _summary(evaluate(g, cfg, trajectories(speed), keys, metrics_config=metrics_config), metrics_config)
            for name, g in gains.items()}
    return out



"""``jaxvs tune``: tune, compare with Table 1 on held-out runs, export."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import numpy as np

from jaxvs import io, plots, sim
from jaxvs._io_util import jsonable, read_json
from jaxvs.sim import scenarios as S

from ._tune import ObjectiveWeights, TuneConfig, config_hash, make_dataset, sim_config_for, tune

__all__ = ["load_tune_config", "run_tune"]


def load_tune_config(path) -> TuneConfig:
    """TuneConfig from a JSON file of its fields (``weights`` a nested object).
    Unknown keys and bad values raise ValueError naming them."""
    path = Path(path)
    data = read_json(path, "tune config")
    if not isinstance(data, dict):
        raise ValueError(f"tune config {path}: top level must be an object")
    fields = {f.name for f in dataclasses.fields(TuneConfig)}
    unknown = set(data) - fields
    if unknown:
        raise ValueError(f"tune config {path}: unknown keys {sorted(unknown)}; known: {sorted(fields)}")
    if "weights" in data:
        w = data["weights"]
        wfields = {f.name for f in dataclasses.fields(ObjectiveWeights)}
        if not isinstance(w, dict) or set(w) - wfields:
            raise ValueError(f"tune config {path}: weights must be an object with keys from {sorted(wfields)}")
        for k, v in w.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"tune config {path}: weights.{k} must be a finite number >= 0, got {v!r}")
        data["weights"] = ObjectiveWeights(**w)
    try:
        return TuneConfig(**data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"tune config {path}: {exc}") from exc


def _held_out(gains, config, trajs, keys):
    return sim.evaluate(gains, sim_config_for(config), trajs, keys).aggregate


def _start_label(config) -> str:
    return "ViSP adaptive" if config.controller == "pbvs" else f"Table 1 ({config.switch})"


def _table(before, after, label="Table 1 (sat)") -> str:
    axes = ("x", "y", "z", "A", "B")
    lines = [
        f"{'held-out runs':<28}{label:>16}{'tuned':>12}",
    ]
    for i, a in enumerate(axes):
        unit = "cm" if i < 3 else "deg"
        lines.append(f"{'tracking RMS ' + a + ' [' + unit + ']':<28}{before['rms_error'][i]:>16.3f}{after['rms_error'][i]:>12.3f}")
    st_b = float(np.max(before["settling_time"]))
    st_a = float(np.max(after["settling_time"]))
    lines.append(f"{'settling time, worst axis [s]':<28}{st_b:>16.2f}{st_a:>12.2f}")
    lines.append(f"{'settled runs, worst axis':<28}{min(before['settled_fraction']):>16.0%}{min(after['settled_fraction']):>12.0%}")
    lines.append(f"{'chattering, sum TV(u)':<28}{sum(before['chattering']):>16.3f}{sum(after['chattering']):>12.3f}")
    if before.get("lyapunov_violation") is not None:
        lines.append(f"{'Lyapunov violations (mean)':<28}{np.mean(before['lyapunov_violation']):>16.3f}{np.mean(after['lyapunov_violation']):>12.3f}")
    return "\n".join(lines)


def run_tune(config: TuneConfig, out: Path, *, resume: bool = False, progress: bool = True, force: bool = False) -> dict:
    """Tune, evaluate on held-out runs, export ``OUT/tuned_gains.json`` with
    the loss curve, an Exp. I before/after figure and ``tune_summary.json``;
    returns the summary. A folder that already holds a finished run's gains
    is refused unless ``resume`` (continue its checkpoint) or ``force``
    (start afresh, overwriting). If the objective diverges (``summary["diverged"]``),
    the best gains validated before it are exported."""
    from jaxvs._io_util import atomic_savefig, atomic_write_json, new_figure

    out = Path(out)
    if (out / "tuned_gains.json").exists() and not (resume or force):
        raise ValueError(f"{out} already holds a tuned run (tuned_gains.json); pass --resume to continue it, "
                         f"--force to overwrite it, or choose another --out")
    if (out / "checkpoint.npz").exists() and not (resume or force):
        raise ValueError(f"{out} holds the checkpoint of an unfinished run; pass --resume to continue it, "
                         f"--force to start afresh, or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    if force and not resume:
        (out / "checkpoint.npz").unlink(missing_ok=True)
    t0 = time.perf_counter()
    result = tune(config, checkpoint=out / "checkpoint.npz", resume=resume, progress=progress)
    test, test_keys = make_dataset(config.test_runs, config.seed + 2000, config.duration)
    before = _held_out(result.initial_gains, config, test, test_keys)
    after = _held_out(result.gains, config, test, test_keys)
    # Held-out objective, same weights, both gain sets (float64 as in training).
    with jax.enable_x64(config.float64):
        from ._tune import objective_jit

        dtype = np.float64 if config.float64 else np.float32
        cfg = sim_config_for(config, dtype)
        t64 = jax.tree_util.tree_map(lambda x: np.asarray(x, dtype), test)

        n, step = config.test_runs, config.val_runs
        # The objective is a mean over runs: in validation-sized chunks it
        # is the same number (float rounding) and reuses the validation's
        # compiled program instead of compiling one for the held-out shape.
        chunks = [(i, i + step) for i in range(0, n, step)] if step and n % step == 0 else [(0, n)]

        def obj(g):
            parts = [float(objective_jit(g.to_raw(), cfg, jax.tree_util.tree_map(lambda x: x[a:b], t64), test_keys[a:b],
                                         config.weights, config.phi)) for a, b in chunks]
            return sum(parts) / len(parts)
        obj_before, obj_after = obj(result.initial_gains), obj(result.gains)
    metrics = {"held_out_runs": config.test_runs, "objective": {"table1": obj_before, "tuned": obj_after},
               "table1": before, "tuned": after}
    gains_path = io.save_gains(out / "tuned_gains.json", result.gains, switch=config.switch, law=config.law,
                               metrics=jsonable(metrics), config_hash=config_hash(config),
                               notes=f"jaxvs tune, {result.steps_run} steps, seed {config.seed}"
                                     + (" (stopped: the objective diverged; best gains before it)" if result.diverged else ""))
    # Loss curve.
    fig, ax = new_figure(figsize=(7, 4))
    ax.plot(np.arange(1, len(result.history["train"]) + 1), result.history["train"], lw=1, label="training minibatch")
    vs, vl = zip(*result.history["val"])
    ax.plot(vs, vl, "o-", label="validation")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("objective")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    atomic_savefig(fig, out / "loss.png", dpi=110)
    # Before / after on Exp. I.
    cfg32 = sim_config_for(config)
    run = jax.jit(sim.rollout)
    traces = {_start_label(config): run(result.initial_gains, cfg32, S.exp1(5.0), jax.random.key(config.seed)),
              "tuned": run(result.gains, cfg32, S.exp1(5.0), jax.random.key(config.seed))}
    plots.plot_errors(traces, cfg32.dt, out / "exp1_before_after.png", title=f"Exp. I true error: {_start_label(config)} vs tuned")
    summary = {"config": dataclasses.asdict(config), "config_hash": config_hash(config), "steps_run": result.steps_run,
               "stopped_early": result.stopped_early, "diverged": result.diverged, "seconds": time.perf_counter() - t0, "metrics": jsonable(metrics),
               "gains_file": str(gains_path)}
    atomic_write_json(out / "tune_summary.json", summary)
    print()
    print(_table(before, after, _start_label(config)))
    print(f"{'objective (held out)':<28}{obj_before:>16.3f}{obj_after:>12.3f}")
    g = result.gains.as_dict()
    print("tuned gains (x, y, z, A, B): " + " | ".join(f"{k} " + " ".join(f"{v:.3g}" for v in g[k])
                                                      for k in g if k not in ("phi", "margin", "beta")))
    print(f"exported: {gains_path}  ({time.perf_counter() - t0:.0f} s; loss.png, exp1_before_after.png in {out})")
    return summary

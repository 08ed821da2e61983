"""``jaxvs tune``: tune, compare with Table 1 on held-out runs, export."""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from jaxvs import io, plots, sim
from jaxvs._io_util import jsonable, read_json
from jaxvs.sim import scenarios as S

from jaxvs.stats import PairedComparison, bootstrap_interval
from jaxvs.sim.mismatch import NO_MISMATCH, Mismatch

from ._tune import ObjectiveWeights, TuneConfig, TuningWarning, config_hash, initial_gains, sim_config_for, tune

__all__ = ["load_tune_config", "run_tune", "check_out", "held_out"]


def load_tune_config(path) -> TuneConfig:
    """TuneConfig from a JSON file of its fields (``weights`` a nested object).
    Unknown keys and bad values raise ValueError naming them."""
    path = Path(path)
    data = read_json(path, "tune config")
    if not isinstance(data, dict):
        raise ValueError(f"tune config {path}: top level must be an object")
    fields = {f.name for f in dataclasses.fields(TuneConfig)}
    if "estimator_gradient" in data:  # SimConfig's name for the same setting
        if "gradient" in data and data["gradient"] != data["estimator_gradient"]:
            raise ValueError(f"tune config {path}: gradient and estimator_gradient (the same setting) disagree")
        data["gradient"] = data.pop("estimator_gradient")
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
    for name in ("mismatch", "test_mismatch"):
        if name in data:
            data[name] = NO_MISMATCH if data[name] is None else Mismatch.from_dict(data[name], name=f"tune config {path}: {name}")
    if isinstance(data.get("beta_max"), list):
        data["beta_max"] = tuple(data["beta_max"])
    try:
        return TuneConfig(**data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"tune config {path}: {exc}") from exc


def held_out(gains, config, data, result: bool = False):
    """Aggregate metrics plus the success rate (valid and the final error
    inside the settle tolerance on every axis) and its Wilson interval of
    gains on a run set of `make_sets` (``data``:
    trajectories, keys, faults; ``result``: also the EvalResult), as
    ``jaxvs tune``'s held-out table computes them."""
    trajs, keys, faults = data
    res = sim.evaluate(gains, sim_config_for(config), trajs, keys, faults=_as32(faults))
    out = dict(res.aggregate)
    iv = res.success_interval()
    out["success_rate"], out["success_interval"] = iv.value, [iv.lo, iv.hi]
    return (out, res) if result else out


#: The Exp. I figure's rollout (one jitted function: the warm-up compiles what the figure calls).
_rollout = jax.jit(sim.rollout)


def _warm_up(config: TuneConfig):
    """Compile the held-out evaluation and the Exp. I figure's rollout with the
    shapes run_tune will call them with (Exp. I's start held still as the
    runs), so that their compiles overlap the optimizer steps instead of
    following them."""
    n_steps = int(round(config.duration * S.PAPER_FRAME_RATE))
    trajs = jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x)[None], config.test_runs, 0), S.static(S.EXP1_INITIAL, n_steps))
    keys = jax.random.split(jax.random.key(0), config.test_runs)
    gains = initial_gains(config)
    with jax.enable_x64(config.float64):
        faults = config.test_mismatch.sample(jax.random.key(0), config.test_runs, np.float64 if config.float64 else np.float32)[0]
        held_out(gains, config, (jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64 if config.float64 else np.float32), trajs),
                                  keys, faults))
    jax.block_until_ready(_rollout(gains, sim_config_for(config), S.exp1(5.0), jax.random.key(config.seed)))


def _warm_up_after_first_step(config: TuneConfig):
    """A tune() callback that starts `_warm_up` in a thread after the first step."""
    import threading

    started = []

    def callback(info):
        if not started and config.controller == "smc":
            started.append(threading.Thread(target=_warm_up, args=(config,), name="jaxvs-warm-up", daemon=True))
            started[0].start()

    return callback


def _as32(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32) if np.issubdtype(np.asarray(x).dtype, np.floating)
                                  else np.asarray(x), tree)


def _start_label(config) -> str:
    return "ViSP adaptive" if config.controller == "pbvs" else f"Table 1 ({config.switch})"


def _table(cols: dict) -> str:
    """The held-out table: one column per (label, aggregate) in ``cols``."""
    axes = ("x", "y", "z", "A", "B")
    width = 14
    names = list(cols)
    lines = [f"{'held-out runs':<30}" + "".join(f"{n:>{width}}" for n in names)]

    def row(label, values, fmt):
        lines.append(f"{label:<30}" + "".join(f"{v:>{width}{fmt}}" if v is not None else f"{'-':>{width}}" for v in values))

    row("success rate", [cols[n]["success_rate"] for n in names], ".0%")
    if all("success_interval" in cols[n] for n in names):
        lines.append(f"{'  95 % interval':<30}" + "".join(
            f"{'[{:.0f}, {:.0f}]'.format(*(100 * np.asarray(cols[n]['success_interval']))):>{width}}" for n in names))
    lines.append(f"{'runs target lost / diverged':<30}" + "".join(
        f"{str(cols[n].get('n_target_lost', 0)) + ' / ' + str(cols[n].get('n_diverged', 0)):>{width}}" for n in names))
    for i, a in enumerate(axes):
        unit = "cm" if i < 3 else "deg"
        row(f"tracking RMS {a} [{unit}]", [cols[n]["rms_error"][i] for n in names], ".3f")
    row("settling time, worst axis [s]", [float(np.max(cols[n]["settling_time"])) for n in names], ".2f")
    row("settled runs, worst axis", [min(cols[n]["settled_fraction"]) for n in names], ".0%")
    row("chattering, sum TV(u)", [sum(cols[n]["chattering"]) for n in names], ".3f")
    if all(cols[n].get("lyapunov_violation") is not None for n in names):
        row("Lyapunov violations (mean)", [float(np.mean(cols[n]["lyapunov_violation"])) for n in names], ".3f")
    if all("objective" in cols[n] for n in names):
        row("objective (normalized)", [cols[n]["objective"] for n in names], ".3f")
    if all("objective_interval" in cols[n] for n in names):
        lines.append(f"{'  95 % interval':<30}" + "".join(
            f"{'[{:.2f}, {:.2f}]'.format(*cols[n]['objective_interval']):>{width}}" for n in names))
    return "\n".join(lines)


def _p(p: float) -> str:
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


def _paired_lines(label: str, comparisons: dict) -> list:
    """One line per held-out set: the start against tuned, paired on the same runs."""
    out = [f"paired on the same runs, tuned against {label} (McNemar's exact test on success; "
           f"sign-flip test and bootstrap interval on the objective):"]
    for which, c in comparisons.items():
        ds = c.success_b.value - c.success_a.value
        d = c.value_difference
        out.append(f"  {which:<9} success {ds * 100:+.0f} points (only tuned {c.success_only_b}, only {label} "
                   f"{c.success_only_a} runs), {_p(c.success_p)}; objective {d.value:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}], "
                   f"{_p(c.value_p)}: {c.verdict().replace('B better', 'tuned better').replace('A better', label + ' better')}")
    return out


def check_out(out, *, resume: bool = False, force: bool = False) -> str:
    """What [`run_tune`][tuning.run_tune] will do with folder ``out`` (one line, for
    ``jaxvs tune --check``), or ValueError saying why it would refuse it: a
    finished run's gains without ``resume`` or ``force``, an unfinished run's
    checkpoint without either, a folder that cannot be written."""
    import os

    out = Path(out)
    gains, checkpoint = (out / "tuned_gains.json").exists(), (out / "checkpoint.npz").exists()
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    if gains and not (resume or force):
        raise ValueError(f"{out} already holds a tuned run (tuned_gains.json); pass --resume to continue it, "
                         f"--force to overwrite it, or choose another --out")
    if resume and not force and gains and not checkpoint:
        raise ValueError(f"{out} holds a finished run's gains (tuned_gains.json) but no checkpoint.npz to resume; "
                         f"--resume would start afresh over them: pass --force to overwrite them, or choose another --out")
    if checkpoint and not (resume or force):
        raise ValueError(f"{out} holds the checkpoint of an unfinished run; pass --resume to continue it, "
                         f"--force to start afresh, or choose another --out")
    existing = next(p for p in (out, *out.parents) if p.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: {existing} is not writable")
    if resume and checkpoint and not force:
        return f"--out {out}: continues the checkpoint there (a checkpoint of another config is refused when the run starts)"
    if force and (gains or checkpoint):
        return f"--out {out}: the run there is overwritten (--force)"
    return f"--out {out}: a new run" + ("" if out.exists() else " (the folder is created)")


def run_tune(config: TuneConfig, out: Path, *, resume: bool = False, progress: bool = True, force: bool = False) -> dict:
    """Tune, evaluate on held-out runs, export ``OUT/tuned_gains.json`` with
    the loss curve, an Exp. I before/after figure and ``tune_summary.json``;
    returns the summary. A folder that already holds a finished run's gains
    is refused unless ``resume`` (continue its checkpoint) or ``force``
    (start afresh, overwriting). If the objective diverges (``summary["diverged"]``),
    the best gains validated before it are exported."""
    from jaxvs._io_util import atomic_savefig, atomic_write_json, new_figure

    out = Path(out)
    check_out(out, resume=resume, force=force)
    out.mkdir(parents=True, exist_ok=True)
    if force and not resume:
        (out / "checkpoint.npz").unlink(missing_ok=True)
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # printed below in one line, with the table
        warnings.simplefilter("ignore", TuningWarning)
        result = tune(config, checkpoint=out / "checkpoint.npz", resume=resume, progress=progress,
                      callbacks=[_warm_up_after_first_step(config)])
    with jax.enable_x64(config.float64):
        problem = result.problem  # the run's sets and normalization
        sets = {"nominal": problem.sets["test"], "mismatch": problem.sets["test_mismatch"]}
        cols, objectives, comparisons = {}, {}, {}
        for which, data in sets.items():
            per_run = {}
            for who, g in (("table1", result.initial_gains), ("tuned", result.gains)):
                agg, res = held_out(g, config, data, result=True)
                losses = problem.gains_run_losses(g, "test" if which == "nominal" else "test_mismatch")
                agg["objective"] = float(np.mean(losses))
                if len(losses) >= 2:  # one run has no spread to resample
                    iv = bootstrap_interval(losses, seed=config.seed)
                    agg["objective_interval"] = [iv.lo, iv.hi]
                cols[(which, who)] = agg
                objectives[f"{who}_{which}"] = agg["objective"]
                per_run[who] = (res.success, losses)
            if config.test_runs >= 2:
                comparisons[which] = PairedComparison.of(per_run["table1"][0], per_run["tuned"][0], per_run["table1"][1],
                                                         per_run["tuned"][1], seed=config.seed)
    before, after = cols[("nominal", "table1")], cols[("nominal", "tuned")]
    obj_before, obj_after = objectives["table1_nominal"], objectives["tuned_nominal"]
    limits = result.limits
    margin = None if limits is None or limits.dt is None else limits.margin(result.gains).tolist()
    limits_record = None
    if limits is not None:
        limits_record = {"beta_max": list(limits.beta_max),
                         "source": "TuneConfig.beta_max" if result.command_limits is None else result.command_limits.as_dict(),
                         "discrete": dict({k: v for k, v in limits.as_dict().items() if k != "beta_max"}, margin=margin,
                                          table1_margin=None if limits.dt is None else limits.margin(result.initial_gains).tolist())}
    metrics = {"held_out_runs": config.test_runs, "objective": {"table1": obj_before, "tuned": obj_after, **objectives},
               "table1": before, "tuned": after, "mismatch": {"table1": cols[("mismatch", "table1")], "tuned": cols[("mismatch", "tuned")],
                                                               "distribution": config.test_mismatch.as_dict()},
               "training_mismatch": config.mismatch.as_dict(), "normalization": result.normalization,
               "objective_form": config.objective, "paired": {k: c.as_dict() for k, c in comparisons.items()},
               "validation_improved": result.improved, "warnings": list(result.warnings)}
    if config.model is not None:  # the cell the gains were tuned for
        from jaxvs.identify import IdentifiedModel

        metrics["model"] = {"file": str(config.model), **IdentifiedModel.load(config.model).as_dict()}
    gains_path = io.save_gains(out / "tuned_gains.json", result.gains, switch=config.switch, law=config.law,
                               metrics=jsonable(metrics), config_hash=config_hash(config), limits=jsonable(limits_record),
                               normalization=result.normalization,
                               notes=f"jaxvs tune, {result.steps_run} steps, seed {config.seed}"
                                     + (" (stopped: the objective diverged; best gains before it)" if result.diverged else "")
                                     + "".join(f" WARNING: {w}" for w in result.warnings))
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
    run = _rollout
    traces = {_start_label(config): run(result.initial_gains, cfg32, S.exp1(5.0), jax.random.key(config.seed)),
              "tuned": run(result.gains, cfg32, S.exp1(5.0), jax.random.key(config.seed))}
    plots.plot_errors(traces, cfg32.dt, out / "exp1_before_after.png", title=f"Exp. I true error: {_start_label(config)} vs tuned")
    summary = {"config": dataclasses.asdict(config), "config_hash": config_hash(config), "steps_run": result.steps_run,
               "validation_improved": result.improved, "warnings": list(result.warnings),
               "stopped_early": result.stopped_early, "diverged": result.diverged, "seconds": time.perf_counter() - t0, "metrics": jsonable(metrics),
               "gains_file": str(gains_path)}
    atomic_write_json(out / "tune_summary.json", summary)
    print()
    label = "Table 1" if config.controller == "smc" else "ViSP"
    print(_table({f"{label} nom": before, "tuned nom": after, f"{label} mism": cols[("mismatch", "table1")],
                  "tuned mism": cols[("mismatch", "tuned")]}))
    print(f"(nom: {config.test_runs} held-out runs of the nominal model; mism: {config.test_runs} others with "
          f"{_describe(config.test_mismatch)}; trained on {_describe(config.mismatch)}"
          + (f"; the target comes to rest for the last {config.rest:g} s of each run" if config.rest else "") + ")")
    if comparisons:
        print("\n".join(_paired_lines(label, comparisons)))
    for w in result.warnings:
        print(f"warning: {w}")
    g = result.gains.as_dict()
    print("tuned gains (x, y, z, A, B): " + " | ".join(f"{k} " + " ".join(f"{v:.3g}" for v in g[k])
                                                      for k in g if k not in ("phi", "margin")))
    if limits is not None:
        src = ("TuneConfig.beta_max" if result.command_limits is None else
               f"{result.command_limits.source['robot_name']} joint speeds x {config.robot_margin:g} / "
               f"{config.max_image_motion:g} px per frame: " + " ".join(result.command_limits.limiting()))
        print("beta_max: " + " ".join(f"{v:.3g}" for v in limits.beta_max) + f"  ({src})")
        if margin is not None:
            print("30 Hz sampled-data margin (>= {:.2g} kept): ".format(limits.min_margin) + " ".join(f"{v:.2f}" for v in margin))
    print(f"exported: {gains_path}  ({time.perf_counter() - t0:.0f} s; loss.png, exp1_before_after.png in {out})")
    return summary


def _describe(m) -> str:
    return m.describe()

"""The ``jaxvs`` command line."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from . import __version__
from ._cli_checks import check_outputs_not_inputs
from ._io_util import OutputLock, check_writable_file, check_writable_folder, jsonable
from .control import paper_gains

#: The paper's camera rate [frames/s]: jaxvs.camera.PAPER_FRAME_RATE (kept here: no jax import to parse flags).
PAPER_FRAME_RATE = 30.0


_SCENARIO_CHOICES = ("exp1", "exp2", "random")
_SENSING_CHOICES = ("paper", "ideal")  # jaxvs.sim.SENSING (kept here: no jax import to parse flags; tested equal)
_ARM_CHOICES = ("paper", "ideal", "runtime")  # jaxvs.sim.ARMS (the same; tested equal)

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


class CLIError(Exception):
    """A bad argument or file: printed as one line, exit status 2."""


#: Exit status of ``jaxvs tune`` when the objective diverged (the best gains
#: before it are exported); 2 is bad input, 0 success.
EXIT_DIVERGED = 3


def _positive_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


def _nonnegative_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def _int_at_least(minimum: int):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
        if v < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text!r}")
        return v

    return parse


_positive_int = _int_at_least(1)


def _bounded_int(lo: int, hi: int):
    at_least = _int_at_least(lo)

    def parse(text):
        v = at_least(text)
        if v > hi:
            raise argparse.ArgumentTypeError(f"must be at most {hi}, got {text[:40]}")
        return v

    return parse

#: Seeds: 0 to 2**30 (derived seeds add offsets; JAX keys take 32-bit seeds
#: without x64).
MAX_SEED = 2**30
#: Shortest and longest run a duration flag may ask for [s]: at least 2
#: frames at 30 fps, at most an hour.
MIN_DURATION, MAX_DURATION = 2.0 / PAPER_FRAME_RATE, 3600.0
#: Most runs one command may ask for.
MAX_RUNS = 10**7


def _seed(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}")
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_SEED}], got {text[:40]}")
    return v


def _duration(text):
    v = _positive_float(text)
    if not MIN_DURATION - 1e-9 <= v <= MAX_DURATION:
        raise argparse.ArgumentTypeError(f"must be between {MIN_DURATION:.3f} s (2 frames at 30 fps) and {MAX_DURATION:g} s, got {text[:40]}")
    return v


def _runs(text):
    v = _positive_int(text)
    if v > MAX_RUNS:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_RUNS}, got {text[:40]}")
    return v


_FORMS = ("implicit", "explicit", "paper")
_SWITCH_CHOICES = ("sign", "sat")


class _Once(argparse.Action):
    """Store a value once: the same setting given twice (``--law`` and its
    alias ``--form``, or ``--switch`` and the old ``--law sign|sat``) with
    different values is an error naming both flags."""

    def _store(self, parser, namespace, dest, value, option_string):
        given = getattr(namespace, "_given", None) or {}
        previous = given.get(dest)
        if previous is not None and previous[1] != value:
            parser.error(f"argument {option_string} {value}: conflicts with {previous[0]} {previous[1]}")
        given[dest] = (option_string, value)
        namespace._given = given
        setattr(namespace, dest, value)

    def __call__(self, parser, namespace, value, option_string=None):
        self._store(parser, namespace, self.dest, value, option_string)


class _LawAction(_Once):
    """``--law``: the control-law form, as the API's ``law=`` (implicit |
    explicit | paper). Its old meaning, the switching function (``--law sign|sat``,
    now ``--switch``), still works."""

    def __init__(self, *args, allow_switch: bool = True, **kwargs):
        self.allow_switch = allow_switch
        super().__init__(*args, **kwargs)

    def __call__(self, parser, namespace, value, option_string=None):
        if value in _FORMS:
            self._store(parser, namespace, "form", value, option_string)
        elif value in _SWITCH_CHOICES and self.allow_switch:
            self._store(parser, namespace, "switch", value, option_string)
        else:
            extra = " (sign and sat, the old meaning of --law, are --switch)" if self.allow_switch else ""
            parser.error(f"argument --law: invalid choice {value!r}; choose implicit, explicit or paper{extra}")


def _gains(args):
    from . import io

    if getattr(args, "params", None):
        try:
            gains = io.load_gains(args.params)
            meta = io.read_gains_file(args.params)
        except (FileNotFoundError, ValueError) as exc:
            raise CLIError(f"--params: {exc}") from exc
        if meta.get("controller") == "pbvs":
            return gains, "sat", "pbvs", str(args.params)
        return gains, meta["switch"], meta["law"], str(args.params)
    switch = getattr(args, "switch", None) or "sat"
    return paper_gains(switch), switch, None, f"Table 1 ({switch})"


def _trajectories(name: str, runs: int, seed: int, duration: float | None):
    import jax

    from .sim import scenarios as S

    from ._cli_checks import check_evaluation_fits

    default = {"exp1": 5.0, "exp2": 35.0}.get(name, 10.0)
    check_evaluation_fits(runs, int(round((duration or default) * PAPER_FRAME_RATE)), PAPER_FRAME_RATE)
    keys = jax.random.split(jax.random.key(seed), runs)
    if name == "exp1":
        return S.stack([S.exp1(duration or 5.0)] * runs)
    if name == "exp2":
        return S.stack([S.exp2(k, duration=duration or 35.0) for k in keys])
    n_steps = int(round((duration or 10.0) * PAPER_FRAME_RATE))
    return S.random_smooth_batch(keys, n_steps)


def _sim_config(switch: str, law: str | None, form: str | None, camera=None, sensing: str | None = None,
                arm: str | None = None):
    from .sim import DEFAULT_ARM, DEFAULT_SENSING, default_sim_config

    kwargs = {"camera": camera, "sensing": sensing or DEFAULT_SENSING, "arm": arm or DEFAULT_ARM}
    if law == "pbvs":  # a PBVS gains file
        return default_sim_config(controller="pbvs", **kwargs)
    return default_sim_config(law=form or law or "implicit", switch=switch, **kwargs)


def _resolution(text):
    """WIDTHxHEIGHT -> the paper lens on a sensor of that many pixels (same field of view)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (e.g. 320x240), got {text!r}")
    if not (16 <= w <= 4096 and 16 <= h <= 4096) or w * 3 != h * 4:
        raise argparse.ArgumentTypeError(f"expected a 4:3 size between 16 and 4096 px (the paper sensor's aspect), got {text!r}")
    return w, h


def _load_camera(path, flag: str = "--camera"):
    from . import io

    try:
        return io.load_camera(path)
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(f"{flag}: {exc}") from exc


def _load_typed(path, flag, expected):
    from . import io

    try:
        gains = io.load_gains(path)
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(f"{flag}: {exc}") from exc
    if type(gains).__name__ != expected:
        raise CLIError(f"{flag}: {path} holds {type(gains).__name__}, expected {expected}")
    return gains


def _cmd_compare(args) -> int:
    from ._io_util import atomic_write_json
    from .sim import compare as K

    smc = _load_typed(args.params, "--params", "Gains") if args.params else None
    pbvs = _load_typed(args.pbvs_params, "--pbvs-params", "PBVSGains") if args.pbvs_params else None
    controllers = K.default_controllers(smc, pbvs, law=args.form or "implicit", sensing=args.sensing, arm=args.arm)
    d = args.duration
    scenarios = K.default_scenarios(args.runs, args.seed, exp1_duration=d or 5.0, exp2_duration=d or 35.0,
                                    random_duration=d or 10.0, exp2_runs=max(1, min(args.runs, 8)))
    result = K.compare_controllers(controllers, scenarios)
    out = Path(args.out)
    atomic_write_json(out, jsonable({"runs": args.runs, "seed": args.seed, "controllers": list(controllers),
                                     "gains_files": {"smc": args.params, "pbvs": args.pbvs_params}, "comparison": result}))
    fig = K.plot_comparison(result, out.with_suffix(".png"))
    print(K.format_comparison(result))
    print(f"wrote {out} and {fig}")
    return 0


def _cmd_simulate(args) -> int:
    import jax
    import numpy as np

    from . import plots
    from ._io_util import atomic_savez, atomic_write_json
    from .camera import PAPER_PIXEL_PITCH, paper_camera
    from .sim import rollout
    from .sim.metrics import run_metrics

    gains, switch, law, source = _gains(args)
    if args.camera:
        if args.resolution is not None:
            raise CLIError("--resolution: the camera file (--camera) fixes the image size; pass one of them")
        camera = _load_camera(args.camera)
        width, height = camera.size
    else:
        width, height = args.resolution or (640, 480)
        camera = paper_camera(pixel_pitch=PAPER_PIXEL_PITCH * 640 / width, width=width, height=height)
    # Rendered images carry the renderer's own pixel error: the analytic run
    # beside them uses the preset calibrated on those renders.
    cfg = _sim_config(switch, law, args.form, camera, sensing=args.sensing or ("ideal" if args.render else None),
                      arm=args.arm)
    if args.video and not args.render:
        raise CLIError("--video needs --render")
    if args.target and not args.render:
        raise CLIError("--target needs --render (the analytic loop has no image)")
    out = Path(args.out)
    if args.video:
        check_writable_file(args.video, "--video")
    traj = jax.tree_util.tree_map(lambda x: x[0], _trajectories(args.scenario, 1, args.seed, args.duration))
    key = jax.random.key(args.seed)
    analytic = jax.jit(rollout)(gains, cfg, traj, key)
    extra = {}
    if args.render:
        trace, extra, video = _rendered(args, gains, cfg, traj, key, out)
    else:
        trace = analytic
    out.mkdir(parents=True, exist_ok=True)
    atomic_savez(out / "trace.npz", **{k: np.asarray(v) for k, v in vars(trace).items()}, **extra)
    metrics = run_metrics(trace, gains, cfg.dt, cfg.smc.surface_scale)
    mode = "rendered" if args.render else "analytic"
    atomic_write_json(out / "metrics.json", jsonable({
        "scenario": args.scenario, "gains": source, "law": cfg.smc.law, "switch": switch, "seed": args.seed,
        "mode": mode, "resolution": [width, height], "metrics": jax.device_get(metrics)}))
    title = f"{args.scenario}, {cfg.smc.law} {switch}" + (" (rendered images)" if args.render else "")
    plots.plot_surface_control_vdot(trace, cfg.dt, out / "surface_control_vdot.png", eps=getattr(gains, "eps", None), title=title)
    plots.plot_pose(trace, cfg.dt, out / "pose.png", desired=cfg.desired_pose, title=f"{title}: relative pose")
    final = np.asarray(metrics["final_error"])
    print(f"{args.scenario} ({cfg.smc.law} {switch}, {source}, {mode} camera {width}x{height}): final |e| x {final[0]:.2f} "
          f"y {final[1]:.2f} z {final[2]:.2f} cm, A {final[3]:.2f} B {final[4]:.2f} deg")
    if args.render:
        _print_mode_table(analytic, trace)
    written = ["trace.npz", "metrics.json", "surface_control_vdot.png", "pose.png"] + (
        ["frames.png", str(video), "camera_raw.mkv"] if args.render else [])
    print(f"wrote {out}/: " + ", ".join(written))
    return 0


def _print_mode_table(analytic, rendered):
    """Final true error and estimation error of the analytic and the rendered loop (same run)."""
    import numpy as np

    from .sim.metrics import REPORT_SCALE

    print("| camera | final e x [cm] | y [cm] | z [cm] | A [deg] | B [deg] | est. error RMS x, y, z [mm] (last 80 %) | A, B [deg] |")
    print("|---|---|---|---|---|---|---|---|")
    for name, tr in (("analytic", analytic), ("rendered", rendered)):
        final = np.asarray(tr.e_true)[-1] * REPORT_SCALE
        err = np.asarray(tr.est_pose)[:, :5] - np.asarray(tr.true_relative)[:, :5]
        rms = np.sqrt(np.mean(err[err.shape[0] // 5:] ** 2, 0)) * np.array([1000, 1000, 1000, REPORT_SCALE[3], REPORT_SCALE[4]])
        print(f"| {name} | " + " | ".join(f"{v:+.2f}" for v in final) + f" | {rms[0]:.2f}, {rms[1]:.2f}, {rms[2]:.2f} | {rms[3]:.2f}, {rms[4]:.2f} |")


def _rendered(args, gains, cfg, traj, key, out):
    """The loop on MuJoCo-rendered images; the camera view with the features to a video."""
    import numpy as np

    from .sim.metrics import REPORT_SCALE
    from .vision import SceneRenderer, VideoWriter, draw_overlay, rollout_rendered

    cam = cfg.estimator.camera
    video_path = Path(args.video) if args.video else out / "camera.mp4"
    raw_path = out / "camera_raw.mkv"
    target = _render_target(args.target)
    try:
        renderer = SceneRenderer(cam, None if target else cfg.estimator.points_obj, target=target, seed=args.seed)
    except RuntimeError as exc:
        raise CLIError(f"--render: {exc}") from exc
    try:
        writer = VideoWriter(video_path, 1.0 / cfg.dt, cam.size)
    except (ValueError, RuntimeError) as exc:
        renderer.close()
        raise CLIError(f"--video: {exc}") from exc
    try:  # the frames as the camera recorded them, lossless: what `jaxvs servo --video` replays
        raw = VideoWriter(raw_path, 1.0 / cfg.dt, cam.size)
    except (ValueError, RuntimeError) as exc:
        renderer.close()
        writer.close(keep=False)
        raise CLIError(f"--render: cannot write {raw_path}: {exc}") from exc

    n = traj.n_steps
    stills = {k: None for k in sorted({0, n // 4, n // 2, n - 1})}

    def on_frame(k, image, det, rec):
        raw.write(image)
        e = np.asarray(rec["e_est"]) * REPORT_SCALE
        text = f"t {k * cfg.dt:5.2f} s  e x {e[0]:+.1f} y {e[1]:+.1f} z {e[2]:+.1f} cm  A {e[3]:+.1f} B {e[4]:+.1f} deg"
        frame = draw_overlay(image, det, cam, cfg.estimator.points_obj, rec["est_pose"], text=text)
        writer.write(frame)
        if k in stills:
            stills[k] = frame

    try:
        with renderer, writer, raw:
            run = rollout_rendered(gains, cfg, traj, key, renderer=renderer, on_frame=on_frame, progress=not args.quiet)
    except ValueError as exc:
        raise CLIError(f"--render: {exc}") from exc
    _write_stills(out / "frames.png", [f for f in stills.values() if f is not None])
    extra = {"detected_pixels": run.detected_pixels, "detected_visible": run.detected_visible, "ambiguous": run.ambiguous}
    return run.trace, extra, video_path


def _render_target(name):
    """The printed target for --target (None: the colour discs)."""
    if name in (None, "discs"):
        return None
    from .vision import ArucoTarget

    return ArucoTarget()


def _write_stills(path, frames):
    """Camera frames (RGB) side by side, 2 per row, as one PNG (atomic)."""
    import cv2
    import numpy as np

    from ._io_util import atomic_write_bytes

    if len(frames) % 2:
        frames = frames + [np.zeros_like(frames[0])]
    rows = [np.hstack(frames[i:i + 2]) for i in range(0, len(frames), 2)]
    ok, png = cv2.imencode(".png", np.ascontiguousarray(np.vstack(rows)[:, :, ::-1]))
    if ok:
        atomic_write_bytes(path, png.tobytes())


def _cmd_faults(args) -> int:
    from ._io_util import atomic_write_json
    from .sim import robustness as R

    faults = None if args.faults in ([], ["all"]) else args.faults
    unknown = [f for f in (faults or []) if f not in R.FAULT_LEVELS]
    if unknown:
        raise CLIError(f"--faults: unknown {unknown}; choose from {list(R.FAULT_LEVELS)} or 'all'")
    gains = {"Table 1 (sat)": paper_gains("sat")}
    if args.params:
        gains[f"tuned ({Path(args.params).name})"] = _load_typed(args.params, "--params", "Gains")
    cfg = _sim_config("sat", None, args.form, sensing=args.sensing, arm=args.arm)
    report = R.robustness_report(gains, cfg, runs=args.runs, duration=args.duration or 5.0, seed=args.seed, faults=faults)
    out = Path(args.out)
    atomic_write_json(out, jsonable({"runs": args.runs, "seed": args.seed, "gains": list(gains), "report": report}))
    fig = R.plot_robustness(report, out.with_suffix(".png"))
    print(R.format_robustness(report))
    print(f"wrote {out} and {fig}")
    return 0


def _cmd_evaluate(args) -> int:
    import jax

    from ._io_util import atomic_write_json
    from .sim import evaluate

    if args.compare:
        return _cmd_compare(args)
    if args.faults is not None:
        return _cmd_faults(args)
    if args.pbvs_params:
        raise CLIError("--pbvs-params is used with --compare (pass a PBVS file alone with --params)")
    gains, switch, law, source = _gains(args)
    cfg = _sim_config(switch, law, args.form, _load_camera(args.camera) if args.camera else None, sensing=args.sensing, arm=args.arm)
    trajs = _trajectories(args.scenario, args.runs, args.seed, args.duration)
    keys = jax.random.split(jax.random.key(args.seed + 1), args.runs)
    res = evaluate(gains, cfg, trajs, keys, chunk_size=args.chunk_size, progress=not args.quiet)
    payload = {
        "scenario": args.scenario, "runs": args.runs, "seed": args.seed, "gains": source,
        "controller": cfg.controller, "law": cfg.smc.law, "switch": switch, "aggregate": res.aggregate,
        "per_run": {k: v for k, v in res.per_run.items()}, "valid": res.valid,
    }
    atomic_write_json(args.out, jsonable(payload))
    agg = res.aggregate
    kind = "PBVS" if cfg.controller == "pbvs" else f"{cfg.smc.law} {switch}"
    print(f"{args.runs} runs of {args.scenario} ({kind}, {source}): {agg['n_valid']} valid, {agg['n_invalid']} flagged "
          f"({agg['n_diverged']} diverged or non-finite, {agg['n_target_lost']} target lost: no measurement in more than "
          f"half the frames)")
    print("  axis        " + "".join(f"{a:>8}" for a in ("x", "y", "z", "A", "B")))
    for name, unit in (("rms_error", "cm|deg"), ("final_error", "cm|deg"), ("settling_time", "s"), ("chattering", "TV")):
        row = agg[name]
        print(f"  {name:<12}" + "".join(f"{v:8.3f}" for v in row) + f"  [{unit}]")
    print(f"wrote {args.out}")
    return 0


def _table3(trace, dt):
    import numpy as np

    from .sim import scenarios as S
    from .sim.metrics import REPORT_SCALE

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


def _cmd_reproduce(args) -> int:
    import jax
    import numpy as np

    from . import plots
    from ._io_util import atomic_write_json, atomic_write_text
    from .control import paper_gains
    from .sim import rollout
    from .sim import scenarios as S
    from .sim.metrics import REPORT_SCALE, run_metrics

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run = jax.jit(rollout)
    dt = 1.0 / PAPER_FRAME_RATE
    tables = {"form": args.form, "table2": {}, "table3": None, "paper": {"table2": PAPER_TABLE2, "table3": PAPER_TABLE3}}
    report = [f"# jaxvs reproduction of the paper's experiments ({args.form} law, seed {args.seed})", ""]
    k_final = int(round(0.5 / dt))
    for switch in ("sign", "sat"):
        gains = paper_gains(switch)
        cfg = _sim_config(switch, None, args.form, sensing=args.sensing, arm=args.arm)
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
    cfg = _sim_config("sat", None, args.form, sensing=args.sensing, arm=args.arm)
    exp2 = S.exp2(jax.random.key(args.seed))
    trace = run(gains, cfg, exp2, jax.random.key(args.seed))
    tables["table3"] = _table3(trace, dt)
    other = "paper" if args.form != "paper" else "implicit"  # the paper's law on the paper's arm next to the default
    tables["table3_" + other] = _table3(run(gains, _sim_config("sat", None, other, sensing=args.sensing, arm=args.arm), exp2, jax.random.key(args.seed)), dt)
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
    from .sim import compare as K

    if args.compare_runs == 0:
        atomic_write_text(out / "report.md", "\n".join(report) + "\n")
        print("\n".join(report))
        print(f"wrote {out}/tables.json, report.md and figures (no controller comparison: --compare-runs 0)")
        return 0
    smc = _load_typed(args.params, "--params", "Gains") if args.params else None
    pbvs = _load_typed(args.pbvs_params, "--pbvs-params", "PBVSGains") if args.pbvs_params else None
    n = args.compare_runs
    comparison = K.compare_controllers(K.default_controllers(smc, pbvs, law=args.form, sensing=args.sensing, arm=args.arm),
                                       K.default_scenarios(n, args.seed, exp2_runs=max(1, min(n, 4))))
    tables["comparison"] = comparison
    atomic_write_json(out / "tables.json", jsonable(tables))
    K.plot_comparison(comparison, out / "comparison.png")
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


def _beta_max(text: str) -> list:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 5 comma-separated numbers (x, y, z, A, B), got {text!r}") from None
    from .io import MAX_GAIN

    if len(values) != 5 or not all(math.isfinite(v) and 0 < v <= MAX_GAIN for v in values):
        raise argparse.ArgumentTypeError(f"must be 5 positive numbers up to {MAX_GAIN:g} (what a gains file holds; m/s on "
                                         f"x, y, z; rad/s on A, B), got {text!r}")
    return values


def _cmd_tune(args) -> int:
    import json

    from tuning import TuneConfig, config_hash, load_tune_config, run_tune

    if args.config:
        try:
            config = load_tune_config(args.config)
        except (FileNotFoundError, ValueError) as exc:
            raise CLIError(f"--config: {exc}") from exc
    else:
        config = TuneConfig()
    import dataclasses

    if args.controller:
        config = dataclasses.replace(config, controller=args.controller)
    if args.sensing:
        config = dataclasses.replace(config, sensing=args.sensing)
    from jaxvs.sim.mismatch import NO_MISMATCH

    try:
        if args.mismatch == "none":
            config = dataclasses.replace(config, mismatch=NO_MISMATCH)
        elif args.mismatch == "default":
            from tuning import TRAIN_MISMATCH

            config = dataclasses.replace(config, mismatch=TRAIN_MISMATCH)
        if args.beta_max is not None:
            config = dataclasses.replace(config, beta_max=tuple(args.beta_max))
        if args.no_discrete_condition:
            config = dataclasses.replace(config, discrete_condition=False)
        if args.gradient:
            config = dataclasses.replace(config, gradient=args.gradient)
        if args.float64:
            config = dataclasses.replace(config, float64=True)
        if args.objective:
            config = dataclasses.replace(config, objective=args.objective)
        if args.final_rest is not None:
            config = dataclasses.replace(config, final_rest=args.final_rest)
        if args.camera:
            _load_camera(args.camera)
            config = dataclasses.replace(config, camera=str(args.camera))
        if args.model:
            if not Path(args.model).is_file():
                raise CLIError(f"--model: no such file {args.model}")
            try:
                config = dataclasses.replace(config, model=str(args.model))
            except ValueError as exc:
                raise CLIError(f"--model: {exc}") from exc
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    from tuning import gain_limits

    try:
        limits, cmd = gain_limits(config)  # beta_max from the robot and camera: refused here if phi + beta0 cannot fit
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    from tuning import check_out

    try:
        plan = check_out(args.out, resume=args.resume, force=args.force)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    if args.check:
        print(f"tune config OK (hash {config_hash(config)}); {plan}")
        if limits is not None:
            print("beta_max: " + " ".join(f"{v:.4g}" for v in limits.beta_max)
                  + ("" if cmd is None else "  (" + " ".join(cmd.limiting()) + ")"))
        print(json.dumps(dataclasses.asdict(config), indent=2))
        return 0
    summary = run_tune(config, Path(args.out), resume=args.resume, progress=not args.quiet, force=args.force)
    if summary.get("diverged"):
        print(f"jaxvs tune: the objective or its gradient became non-finite at step {summary['steps_run']}; "
              f"exported the best gains before it ({summary['gains_file']})", file=sys.stderr)
        return EXIT_DIVERGED
    return 0


def _read_joints(path, n_frames: int, n_joints: int):
    """Joint positions (n_frames, n_joints) from a trace .npz (key q) or a CSV of rows."""
    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise CLIError(f"--joints: no such file {path}")
    try:
        if path.suffix.lower() == ".npz":
            with np.load(path) as data:
                if "q" not in data:
                    raise CLIError(f"--joints: {path} has no array 'q' (a jaxvs simulate trace.npz has)")
                q = np.asarray(data["q"], np.float64)
        else:
            q = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
    except (OSError, ValueError) as exc:
        raise CLIError(f"--joints: cannot read {path}: {exc}") from exc
    if q.ndim != 2 or q.shape[1] != n_joints or q.shape[0] < n_frames or not np.all(np.isfinite(q[:n_frames])):
        raise CLIError(f"--joints: expected at least {n_frames} rows of {n_joints} finite joint positions, got shape {q.shape}")
    return q[:n_frames]


_SERVO_COLUMNS = (["frame", "timestamp", "status", "n_visible"] + [f"twist_{a}" for a in ("vx", "vy", "vz", "wx", "wy", "wz")]
                  + [f"qdot_{i}" for i in range(6)] + [f"u_{a}" for a in ("x", "y", "z", "A", "B")]
                  + [f"pose_{a}" for a in ("X", "Y", "Z", "roll", "pitch", "yaw")] + [f"error_{a}" for a in ("x", "y", "z", "A", "B")])


def _cmd_servo(args) -> int:
    import warnings

    import numpy as np

    from ._io_util import atomic_write_json, atomic_write_text
    from ._progress import progress_bar
    from .camera import default_target
    from .runtime import STATUSES, Servo
    from .servo_log import MIN_LOG_FRAMES, LogRecorder
    from .sim.metrics import REPORT_SCALE
    from .vision import VideoWriter, draw_overlay
    from .vision.capture import FrameSource

    try:
        source = FrameSource(video=args.video, capture=args.capture, fps=args.fps, timestamps=args.timestamps,
                             max_frames=args.max_frames)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    with source:
        frames = iter(source)
        first = next(frames, None)
        if first is None:
            raise CLIError(f"--{'capture' if source.live else 'video'}: {source.name} has no readable frame")
        target = _render_target(args.target)
        try:
            servo = Servo(args.params, camera=args.camera, target=np.asarray(default_target()) if target is None else target,
                          controller=args.controller, allow_unlimited=args.allow_unlimited, latency=args.latency)
        except ValueError as exc:
            text = str(exc)
            flag = "--camera" if text.startswith("camera") else "--latency" if text.startswith("latency") else "--params"
            raise CLIError(f"{flag}: {text.split(': ', 1)[-1]}") from exc
        cam = servo.camera
        if first[0].shape[:2] != (cam.height, cam.width):
            raise CLIError(f"--camera: the camera is {cam.width}x{cam.height} but the frames are "
                           f"{first[0].shape[1]}x{first[0].shape[0]}")
        joints = None if args.joints is None else _read_joints(args.joints, max(source.n_frames or 1, 1), servo.robot.n_joints)
        q = np.asarray(servo.robot.home, np.float64)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        points = np.asarray(servo.config.estimator.points_obj)
        rows, records = [], []
        recorder = LogRecorder(servo.camera, points, servo.robot.name, float(servo.config.dt), source="jaxvs servo")
        fps = source.fps if source.fps > 0 else 1.0 / float(servo.config.dt)
        bar = progress_bar(total=source.n_frames, desc="servo " + ("live" if source.live else "replay"), unit="frame",
                           disable=args.quiet)
        last_t, last_qdot = None, None
        with VideoWriter(out / "annotated.mp4", fps, cam.size) as writer, warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            for k, (bgr, t) in enumerate(_chain(first, frames)):
                if bgr.shape[:2] != (cam.height, cam.width):
                    raise CLIError(f"--video: frame {k} is {bgr.shape[1]}x{bgr.shape[0]}, the camera {cam.width}x{cam.height}")
                rgb = np.ascontiguousarray(bgr[:, :, ::-1])
                if joints is not None:
                    if k >= joints.shape[0]:
                        raise CLIError(f"--joints: {joints.shape[0]} rows for a video of more frames")
                    q = joints[k]
                elif last_t is not None:  # an ideal robot: it ran the last command's joint velocities until now
                    q = q + last_qdot * min(t - last_t, servo.timeout)
                det = servo.detect(rgb)
                cmd = servo.update(det, q, t)
                recorder.add(t, det.pixels, det.visible, q, cmd.joint_velocities, cmd.status)
                last_t, last_qdot = t, np.asarray(cmd.joint_velocities)
                records.append(cmd.as_dict())
                rows.append([cmd.frame, f"{cmd.timestamp:.9g}", cmd.status, cmd.n_visible]
                            + [f"{v:.9g}" for v in (*cmd.twist, *cmd.joint_velocities, *cmd.u, *cmd.pose, *cmd.error)])
                e = np.nan_to_num(cmd.error) * REPORT_SCALE
                text = (f"t {cmd.timestamp:5.2f} s  {cmd.status}  e x {e[0]:+.1f} y {e[1]:+.1f} z {e[2]:+.1f} cm  "
                        f"A {e[3]:+.1f} B {e[4]:+.1f} deg")
                writer.write(draw_overlay(rgb, det, cam, points, np.nan_to_num(cmd.pose, nan=0.0), text=text))
                bar.update(1)
        bar.close()
    notes = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    for note in notes:
        print(f"jaxvs servo: warning: {note}", file=sys.stderr)
    csv = ",".join(_SERVO_COLUMNS) + "\n" + "".join(",".join(str(v) for v in r) + "\n" for r in rows)
    atomic_write_text(out / "commands.csv", csv)
    if len(recorder) >= MIN_LOG_FRAMES:
        recorder.log().save(out / "servo_log.npz")
    counts = {s: sum(r["status"] == s for r in records) for s in STATUSES}
    atomic_write_json(out / "commands.json", jsonable({
        "video": args.video, "capture": args.capture, "params": str(args.params), "camera": args.camera, "joints": args.joints,
        "timestamps": args.timestamps, "fps": fps, "latency_s": servo.latency,
        "frames": len(records), "status_counts": counts, "timeout_s": servo.timeout, "warnings": notes,
        "response": servo.response,
        "units": {"twist": "camera optical frame: m/s (vx, vy, vz), rad/s (wx, wy, wz)", "joint_velocities": "m/s (gantry), rad/s",
                  "u": "x, y, z m/s; A, B rad/s", "pose": "target in the camera frame: m, rad", "error": "m, rad"},
        "commands": records}))
    print(f"{len(records)} frames of {source.name}" + ("" if source.live else f" at {fps:g} fps") + ": "
          + ", ".join(f"{v} {s}" for s, v in counts.items()))
    print(f"wrote {out}/: commands.csv, commands.json, annotated.mp4"
          + (", servo_log.npz (jaxvs identify takes it)" if len(recorder) >= MIN_LOG_FRAMES else ""))
    return 0


def _chain(first, rest):
    yield first
    yield from rest


def _cmd_calibrate(args) -> int:
    from . import io
    from .vision.calibrate import calibrate_camera, read_images
    from .vision.targets import parse_board

    board = parse_board(args.board)
    named = read_images(args.images)
    if args.hand_eye:
        return _hand_eye(args, board, named)
    try:
        result = calibrate_camera([im for _, im in named], board, min_views=args.min_views, names=[n for n, _ in named],
                                  fix_k3=args.fix_k3, fix_tangential=args.fix_tangential)
    except ValueError as exc:
        raise CLIError(f"--images {args.images}: {str(exc).removeprefix('images: ')}") from exc
    c = result.camera
    io.save_camera(args.out, c, calibration={**result.report(), "images": str(args.images)},
                   notes=f"jaxvs calibrate --board {board.spec()}")
    d = ", ".join(f"{v:+.5f}" for v in c.dist_coeffs)
    print(f"{len(result.views)} of {len(named)} images with the board ({board.spec()}); RMS reprojection error "
          f"{result.rms_px:.3f} px")
    print(f"  {c.width}x{c.height}: fx {c.fx:.3f} fy {c.fy:.3f} cx {c.cx:.3f} cy {c.cy:.3f} px (continuous pixels: "
          f"OpenCV's cx, cy + 0.5); k1, k2, p1, p2, k3 = {d}")
    sd = result.std
    print("  std: " + " ".join(f"{k} {sd[k]:.3g}" for k in ("fx", "fy", "cx", "cy") if k in sd) + " px; at the corners "
          + " ".join(f"{k} {v:.2g}" for k, v in result.corner_std_px().items()) + " px"
          + (f" ({', '.join(result.fixed)} fixed at 0)" if result.fixed else ""))
    print(f"  coverage {100 * result.coverage:.0f} % of the image; board tilt {result.tilt_deg[0]:.0f}-{result.tilt_deg[1]:.0f} "
          f"deg, orientations spanning {result.tilt_spread_deg:.0f} deg")
    for w in result.warnings():
        print(f"jaxvs calibrate: warning: {w}", file=sys.stderr)
    if result.rejected:
        print(f"  board not found in: {', '.join(result.rejected)}")
    print(f"wrote {args.out}")
    return 0


def _hand_eye(args, board, named) -> int:
    import numpy as np

    from . import io
    from .robot.description import RV2AJ
    from .vision.handeye import calibrate_hand_eye

    if not args.camera or not args.joints:
        raise CLIError("--hand-eye needs --camera (the calibrated camera file) and --joints (one row per image)")
    camera = _load_camera(args.camera)
    joints = _read_joints(args.joints, len(named), RV2AJ.n_joints)
    if joints.shape[0] != len(named):
        raise CLIError(f"--joints: {joints.shape[0]} rows for {len(named)} images (one row per image, in file-name order)")
    try:
        result = calibrate_hand_eye([im for _, im in named], board, camera, joints, names=[n for n, _ in named])
    except ValueError as exc:
        text = str(exc)
        raise CLIError(f"--{text}" if text.startswith(("joints", "images")) else text) from exc
    err = result.mount_error(RV2AJ)
    io.save_mount(args.out, result.flange_camera, robot_name=RV2AJ.name, mount_error=err,
                  calibration={**result.report(), "images": str(args.images)},
                  notes=f"jaxvs calibrate --hand-eye --board {board.spec()}")
    print(f"{len(result.views)} of {len(named)} views ({result.method}): the board's pose in the base spreads "
          f"{result.board_spread_mm:.2f} mm / {result.board_spread_deg:.2f} deg over them")
    print(f"  mount error against {RV2AJ.name}'s nominal mount: x {err[0] * 1e3:+.2f} y {err[1] * 1e3:+.2f} "
          f"z {err[2] * 1e3:+.2f} mm, roll {np.degrees(err[3]):+.3f} pitch {np.degrees(err[4]):+.3f} "
          f"yaw {np.degrees(err[5]):+.3f} deg")
    print(f"wrote {args.out}")
    return 0


def _cmd_bench(args) -> int:
    from . import bench

    try:
        bench.run(args.device, args.out, batches=args.batches, steps=args.steps, baseline=not args.no_baseline,
                  tuning=not args.no_tuning)
    except (ValueError, ImportError) as exc:
        raise CLIError(str(exc)) from exc
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump): exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())[:2000]} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxvs", description="Position-based visual servoing with sliding-mode control, in JAX.")
    parser.add_argument("--version", action="version", version=f"jaxvs {__version__}")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not use JAX's persistent compilation cache (default: on, in $JAXVS_CACHE_DIR or "
                             "~/.cache/jaxvs/xla; JAXVS_COMPILE_CACHE=0 also turns it off)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def sensing_flag(p, default_help="paper"):
        p.add_argument("--sensing", choices=_SENSING_CHOICES, default=None,
                       help=f"sensing preset: simulated pixel noise and the estimator's assumed noise (default {default_help})")
        p.add_argument("--arm", choices=_ARM_CHOICES, default=None,
                       help=f"the simulated arm: paper (a 50 ms servo lag, one frame of latency, the stop condition), "
                            f"ideal (each frame's joint rates at once) or runtime (the stop condition alone: what "
                            f"jaxvs servo computes, the real arm being the servo) (default {default_help})")

    def law_flags(p, allow_switch=True):
        p.add_argument("--law", action=_LawAction, allow_switch=allow_switch, dest="form", default=None,
                       metavar="{implicit,explicit,paper}",
                       help="control-law form, the API's law= (default: the gains file's, else implicit; paper: eq. 17 "
                            "on the paper's arm, a servo lag, one frame of latency and the stop condition)"
                            + ("; the old --law sign|sat still sets --switch" if allow_switch else ""))
        p.add_argument("--form", choices=_FORMS, action=_Once, default=None, help="old name of --law")
        p.add_argument("--no-compile-cache", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)

    def camera_flag(p):
        p.add_argument("--camera", default=None, metavar="FILE",
                       help="camera file (jaxvs.camera JSON, from jaxvs calibrate): intrinsics and lens distortion "
                            "instead of the paper camera")

    def common(p, duration_help, scenario_default="exp1"):
        p.add_argument("--scenario", choices=_SCENARIO_CHOICES, default=None,
                       help=f"target trajectory (default {scenario_default})")
        p.set_defaults(scenario_default=scenario_default)
        law_flags(p)
        p.add_argument("--switch", choices=_SWITCH_CHOICES, action=_Once, default=None,
                       help="Table-1 switching function when no --params (the API's switch=; default sat)")
        p.add_argument("--params", help="gains file (jaxvs.gains JSON); default Table 1")
        p.add_argument("--seed", type=_seed, default=0, help=f"random seed, 0 to {MAX_SEED} (default 0)")
        p.add_argument("--duration", type=_duration, default=None, help=duration_help)
        sensing_flag(p)

    p = sub.add_parser("simulate", help="one closed-loop run: trace (.npz), metrics and figures")
    common(p, "seconds (default: exp1 5, exp2 35, random 10)")
    p.add_argument("--out", default="runs/simulate", help="output folder")
    p.add_argument("--render", action="store_true",
                   help="close the loop on MuJoCo-rendered camera images and OpenCV features instead of the analytic "
                        "projection (one run, frame by frame); writes a video of the camera view with the features "
                        "(camera.mp4) and the frames as recorded, lossless (camera_raw.mkv: what jaxvs servo replays)")
    p.add_argument("--video", default=None, help="video file for --render (.mp4, .mkv / .avi (lossless FFV1), or .gif for short runs: a GIF keeps every frame in memory; default OUT/camera.mp4)")
    p.add_argument("--resolution", type=_resolution, default=None, metavar="WxH",
                   help="image size, same field of view as the paper lens (default 640x480; 320x240 renders 4x faster)")
    camera_flag(p)
    p.add_argument("--target", choices=("discs", "aruco"), default=None,
                   help="the rendered target for --render: four colour discs (default) or an 8 cm ArUco marker "
                        "(DICT_4X4_50 id 0, its corners the same model points)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate, out_kind="folder")
    p = sub.add_parser("evaluate", help="batched Monte Carlo evaluation in one jit call")
    common(p, "seconds per run (default: exp1 5, exp2 35, random 10)", scenario_default="random")
    p.add_argument("--runs", type=_runs, default=64)
    p.add_argument("--out", default="metrics.json", help="output JSON")
    p.add_argument("--compare", action="store_true",
                   help="compare SMC (Table 1, and --params if given) with PBVS (ViSP-like constant and adaptive gains, "
                        "and --pbvs-params) on exp1, exp2 and random runs with the same seeds; writes OUT and a figure")
    p.add_argument("--pbvs-params", help="tuned PBVS gains file for --compare")
    camera_flag(p)
    p.add_argument("--faults", nargs="*", default=None, metavar="FAULT",
                   help="robustness report: Table-1 gains (and --params) under faults at increasing levels "
                        "(outliers frame_drops occlusion_burst one_marker_hidden latency focal_error mount_error "
                        "joint_speed fast_target; none or 'all': every one)")
    p.add_argument("--chunk-size", type=_bounded_int(1, 10**6), default=None, metavar="RUNS",
                   help="runs per compiled call (default: as many as fit in a quarter of the device memory; "
                        "on CPU at most 4096); a large evaluation prints its plan and a progress bar")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_evaluate, out_kind="file")
    p = sub.add_parser("tune", help="tune per-axis lambda, beta0, eps by gradient and export them")
    p.add_argument("--config", help="TuneConfig as JSON (its field names); default: the built-in config")
    p.add_argument("--out", default="runs/tune", help="output folder (tuned_gains.json, loss.png, ...)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz (refused if it is another config's)")
    p.add_argument("--force", action="store_true", help="overwrite a finished run's gains in OUT (default: refuse)")
    p.add_argument("--check", action="store_true", help="validate the config and --out, print the config, and stop")
    p.add_argument("--controller", choices=("smc", "pbvs"), default=None,
                   help="tune the sliding-mode gains (default) or the classical PBVS gains")
    from jaxvs.sim.mismatch import REST_RAMP, TRAIN_MISMATCH
    from tuning._tune import DEFAULT_FINAL_REST, MIN_RESTING_DURATION, OBJECTIVES, RUN_CAP

    p.add_argument("--mismatch", choices=("default", "none"), default=None,
                   help="train on model mismatch drawn per run (default, jaxvs.sim.mismatch.TRAIN_MISMATCH: "
                        + TRAIN_MISMATCH.describe().replace("%", "%%") + ") or on the nominal model (none)")
    p.add_argument("--objective", choices=OBJECTIVES, default=None,
                   help=f"{OBJECTIVES[0]} (default: each run's terms saturate at {RUN_CAP:g}x Table 1's mean, so a lost or "
                        f"diverged run adds a bounded cost) or {OBJECTIVES[1]} (the plain means, the earlier objective)")
    p.add_argument("--final-rest", type=_nonnegative_float, default=None, metavar="SECONDS",
                   help=f"seconds at the end of every run with the target at rest (it stops over {REST_RAMP:g} s first), "
                        f"so the success band is judged at rest (default {DEFAULT_FINAL_REST:g} on runs of "
                        f"{MIN_RESTING_DURATION:g} s or more; 0: moving to the end)")
    p.add_argument("--beta-max", type=_beta_max, default=None, metavar="X,Y,Z,A,B",
                   help="command limits [m/s, rad/s] beta stays under (default: from the robot's joint speeds and the camera)")
    from jaxvs.sim.closed_loop import ESTIMATOR_GRADIENTS

    p.add_argument("--gradient", choices=ESTIMATOR_GRADIENTS, default=None,
                   help="derivatives through the estimator: as the identity on the pose (default, 3x cheaper) or exact")
    p.add_argument("--float64", action="store_true",
                   help="tune in float64 (default float32: the same runs, gradients within 1 %% in direction; "
                        "docs/numerics.md)")
    camera_flag(p)
    p.add_argument("--model", default=None, metavar="FILE",
                   help="an identified model (jaxvs identify): train and hold out on mismatch centred on it, with widths "
                        "from its intervals (default: the mismatch ranges above)")
    p.add_argument("--no-discrete-condition", action="store_true",
                   help="do not keep the 30 Hz sampled-data margin (default: kept >= 0.5 for the sat switch)")
    p.add_argument("--no-compile-cache", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    sensing_flag(p, "the config's, paper")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_tune, out_kind="folder")
    p = sub.add_parser("reproduce", help="the paper's Exp. I (sign, sat) and Exp. II with Table-1 gains")
    p.add_argument("--out", default="runs/reproduce", help="output folder")
    law_flags(p, allow_switch=False)  # both switches are run
    p.add_argument("--seed", type=_seed, default=0, help=f"random seed, 0 to {MAX_SEED} (default 0)")
    p.add_argument("--params", help="tuned SMC gains file to add to the controller comparison")
    p.add_argument("--pbvs-params", help="tuned PBVS gains file to add to the controller comparison")
    p.add_argument("--compare-runs", type=_bounded_int(0, 10**5), default=8,
                   help="runs per scenario in the controller comparison (0: no comparison)")
    sensing_flag(p)
    p.set_defaults(func=_cmd_reproduce, out_kind="folder")
    p = sub.add_parser("servo", help="run the servo runtime (jaxvs.runtime.Servo) on a recorded video or a live camera: "
                                     "per-frame commands (CSV, JSON) and an annotated video; no robot is driven "
                                     "(a robot program calls Servo.update itself)")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--video", default=None,
                        help="video file (what the camera recorded; e.g. simulate --render's camera_raw.mkv)")
    source.add_argument("--capture", default=None, metavar="DEVICE",
                        help="a live camera: a cv2.VideoCapture device index (0, 1, ...) or a device path; frames are "
                             "timed by the clock as they arrive")
    p.add_argument("--params", required=True, help="gains file (jaxvs.gains JSON)")
    camera_flag(p)
    p.add_argument("--joints", default=None, metavar="FILE",
                   help="joint positions per frame: a trace .npz (array q, as jaxvs simulate writes) or a CSV of rows; "
                        "default: an ideal robot from HOME that runs each frame's joint velocities")
    p.add_argument("--timestamps", default=None, metavar="FILE",
                   help="per-frame times [s] of --video: one a line (text / CSV, first column) or an .npz array t; "
                        "default: frame k at k / fps")
    p.add_argument("--target", choices=("aruco", "discs"), default="aruco",
                   help="the target in the video: an 8 cm ArUco marker (DICT_4X4_50 id 0, default) or the colour discs")
    p.add_argument("--controller", choices=("smc", "pbvs"), default=None, help="refuse a gains file of the other kind")
    p.add_argument("--allow-unlimited", action="store_true",
                   help="accept a gains file without command limits (jaxvs tune writes them; default: refuse it)")
    p.add_argument("--latency", type=_nonnegative_float, default=0.0, metavar="SECONDS",
                   help="the known latency from exposure to the command running, compensated by predicting the "
                        "estimate to then (default 0; below the command time-out)")
    p.add_argument("--fps", type=_positive_float, default=None,
                   help="frame rate of --video for the timestamps, or asked of --capture (default: the source's)")
    p.add_argument("--max-frames", type=_bounded_int(1, 10**9), default=None, metavar="N",
                   help="stop after N frames (a live camera runs until its stream ends or Ctrl-C)")
    p.add_argument("--out", default="runs/servo", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_servo, out_kind="folder")

    from . import _cli_identify

    _cli_identify.add_parser(sub)

    p = sub.add_parser("calibrate", help="calibrate a camera (intrinsics, lens distortion) from images of a board; "
                                         "writes a camera file for --camera")
    p.add_argument("--images", required=True, help="folder of board images (.png, .jpg, ...), all the same size")
    p.add_argument("--board", required=True, metavar="SPEC",
                   help="checkerboard:COLSxROWS:SQUARE_M (inner corners, square side in m) or "
                        "charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT_4X4_50] (squares, square and marker sides in m)")
    p.add_argument("--min-views", type=_bounded_int(3, 10**4), default=6, help="fewest images with the board found (default 6)")
    p.add_argument("--fix-k3", action="store_true", help="hold k3 at 0 (views that do not reach the image corners cannot fit it)")
    p.add_argument("--fix-tangential", action="store_true", help="hold the tangential terms p1, p2 at 0")
    p.add_argument("--hand-eye", action="store_true",
                   help="calibrate the camera's mount on the flange instead (cv2.calibrateHandEye): views of a still "
                        "board at several robot poses; needs --camera and --joints; writes a jaxvs.mount file")
    p.add_argument("--camera", default=None, metavar="FILE", help="with --hand-eye: the calibrated camera file")
    p.add_argument("--joints", default=None, metavar="FILE",
                   help="with --hand-eye: the robot's joints at each image (CSV rows or a .npz array q, in file-name order)")
    p.add_argument("--out", default=None, help="output file: the camera file (jaxvs.camera JSON; default camera.json) "
                                              "or, with --hand-eye, the mount file (default mount.json)")
    p.set_defaults(func=_cmd_calibrate, out_kind="file")
    p = sub.add_parser("bench", help="throughput of the closed loop, estimator and tuner vs a NumPy + filterpy baseline")
    p.add_argument("--device", choices=("cpu", "gpu"), default="cpu")
    p.add_argument("--out", default="bench.json", help="output JSON (a scaling plot is written next to it, .png)")
    p.add_argument("--batches", type=_bounded_int(1, 10**6), nargs="+", default=None,
                   help="closed-loop batch sizes (default cpu: 1 16 256 1024 4096; gpu: 1 ... 100000)")
    p.add_argument("--steps", type=_bounded_int(2, 10**5), default=None, help="closed-loop steps per run (default cpu 150, gpu 1050)")
    p.add_argument("--no-baseline", action="store_true", help="skip the NumPy + filterpy baseline")
    p.add_argument("--no-tuning", action="store_true", help="skip the tuner's steps/s")
    p.set_defaults(func=_cmd_bench, out_kind="file")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    kind = getattr(args, "out_kind", None)
    try:
        _resolve_defaults(args)
        if getattr(args, "out", None) is not None:
            check_outputs_not_inputs(args)
    except (CLIError, ValueError) as exc:
        print(f"jaxvs {args.command}: error: {exc}", file=sys.stderr)
        return 2
    compiles = args.command in _COMPILING_COMMANDS
    if compiles:
        _compile_setup(args)
    try:
        if kind == "folder":
            check_writable_folder(args.out, "--out")
            with OutputLock(args.out, f"jaxvs {args.command}"):
                return int(args.func(args))
        if kind == "file":
            check_writable_file(args.out, "--out")
        return int(args.func(args))
    except (CLIError, ValueError, OSError, OverflowError, RecursionError) as exc:
        # Bad input, a file that cannot be read or written: one line, exit 2.
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"jaxvs {args.command}: error: {message[:2000]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jaxvs {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if compiles:
            from .compilation import report_compiles

            report_compiles(False)


def _exp2_cut_warning(duration: float | None, flag_context: str) -> None:
    """Warn when --duration ends Exp. II before some of its moves (the paper's 35 s run has all six)."""
    if duration is None:
        return
    from .sim.scenarios import EXP2_MOVES

    starts = sorted({(axis, t0) for axis, t0, _, _ in EXP2_MOVES}, key=lambda m: m[1])
    last_tracked = max(t1 for _, _, t1, _ in EXP2_MOVES)
    seen = [m for m in starts if m[1] < duration]
    if not seen:
        print(f"jaxvs: warning: --duration {duration:g} s ends Exp. II{flag_context} before its first move "
              f"({starts[0][0]} at {starts[0][1]:g} s): those runs hold a still target", file=sys.stderr)
    elif duration < last_tracked:
        cut = ", ".join(f"{a} at {t:g} s" for a, t in starts if t >= duration) or "none"
        print(f"jaxvs: warning: --duration {duration:g} s cuts Exp. II{flag_context} short (the paper tracks its last move "
              f"until {last_tracked:g} s); moves not run: {cut}", file=sys.stderr)


def _resolve_defaults(args) -> None:
    """Defaults that depend on other flags, and flags a mode would ignore."""
    if hasattr(args, "scenario_default"):
        given = args.scenario is not None
        if args.command == "evaluate" and (args.compare or args.faults is not None):
            mode = "--compare (exp1, exp2 and random runs)" if args.compare else "--faults (exp1 runs)"
            for flag, value in (("--scenario", args.scenario), ("--switch", args.switch)):
                if value is not None:
                    raise CLIError(f"{flag} is not used by {mode}; leave it out")
            if args.compare:
                _exp2_cut_warning(args.duration, " (the --compare scenario)")
        args.scenario = args.scenario if given else args.scenario_default
        if args.scenario == "exp2" and not (args.command == "evaluate" and (args.compare or args.faults is not None)):
            _exp2_cut_warning(args.duration, "")
    if args.command == "reproduce":
        args.form = args.form or "implicit"
    if args.command == "calibrate":
        if args.out is None:
            args.out = "mount.json" if args.hand_eye else "camera.json"
        if not args.hand_eye and (args.camera or args.joints):
            raise CLIError("--camera and --joints are used with --hand-eye; leave them out")
        if args.hand_eye and (args.fix_k3 or args.fix_tangential):
            raise CLIError("--fix-k3 / --fix-tangential apply to the camera calibration, not --hand-eye")


#: Commands that compile the loop (bench is left out: it measures compile time).
_COMPILING_COMMANDS = ("simulate", "evaluate", "tune", "reproduce", "identify")


def _compile_setup(args) -> None:
    """The persistent compilation cache (unless --no-compile-cache or
    JAXVS_COMPILE_CACHE=0) and "compiling ..." lines (unless --quiet)."""
    from . import compilation

    if not (args.no_compile_cache or compilation.cache_disabled_by_env()):
        try:
            compilation.enable_cache()
        except ValueError as exc:  # an unwritable cache folder must not stop the run
            print(f"jaxvs {args.command}: warning: {exc}; running without the compile cache", file=sys.stderr)
    if not getattr(args, "quiet", False):
        compilation.report_compiles()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

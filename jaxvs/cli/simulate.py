"""``jaxvs simulate``: one closed-loop run (trace, metrics, figures; ``--render``: on rendered images)."""

from __future__ import annotations

from pathlib import Path

from ..files import check_writable_file, jsonable
from ._common import CLIError, controller_label, gains_of, load_camera_flag, sim_config_of, trajectories_of


def cmd_simulate(args) -> int:
    import jax
    import numpy as np

    from .. import plots
    from ..files import atomic_savez, atomic_write_json
    from ..camera import PAPER_PIXEL_PITCH, paper_camera
    from ..sim import rollout
    from ..sim.metrics import run_metrics

    gains, name, settings, source = gains_of(args)
    if args.camera:
        if args.resolution is not None:
            raise CLIError("--resolution: the camera file (--camera) fixes the image size; pass one of them")
        camera = load_camera_flag(args.camera)
        width, height = camera.size
    else:
        width, height = args.resolution or (640, 480)
        camera = paper_camera(pixel_pitch=PAPER_PIXEL_PITCH * 640 / width, width=width, height=height)
    # Rendered images carry the renderer's own pixel error: the analytic run
    # beside them uses the preset calibrated on those renders.
    cfg = sim_config_of(name, settings, args.law, camera, sensing=args.sensing or ("ideal" if args.render else None),
                        arm=args.arm)
    if args.mount:
        import dataclasses

        from ..mount_file import with_mount

        try:
            cfg = dataclasses.replace(cfg, robot=with_mount(cfg.robot, args.mount, "--mount"))
        except ValueError as exc:
            raise CLIError(str(exc)) from exc
    label = controller_label(dict(settings, **({"law": args.law} if args.law else {})), name)
    if args.video and not args.render:
        raise CLIError("--video needs --render")
    if args.target and not args.render:
        raise CLIError("--target needs --render (the analytic loop has no image)")
    out = Path(args.out)
    if args.video:
        check_writable_file(args.video, "--video")
    traj = jax.tree_util.tree_map(lambda x: x[0], trajectories_of(args.scenario, 1, args.seed, args.duration))
    key = jax.random.key(args.seed)
    analytic = jax.jit(rollout)(gains, cfg, traj, key)
    extra = {}
    if args.render:
        trace, extra, video = _rendered(args, gains, cfg, traj, key, out)
    else:
        trace = analytic
    out.mkdir(parents=True, exist_ok=True)
    fields = {k: np.asarray(v) for k, v in vars(trace).items() if k != "controller_state"}
    for path, leaf in jax.tree_util.tree_flatten_with_path(trace.controller_state)[0]:  # a stateful law's state per frame
        fields["controller_state" + jax.tree_util.keystr(path)] = np.asarray(leaf)
    atomic_savez(out / "trace.npz", **fields, **extra)
    if args.render:  # what a replay of camera_raw.mkv needs and the video does not carry (jaxvs servo reads it)
        from ..camera_file import save_camera
        from ..video_sidecar import save_sidecar

        from ..mount_file import save_mount

        save_camera(out / "camera.json", cfg.estimator.camera, notes="the camera of jaxvs simulate --render")
        mount = None
        if args.mount:
            mount = save_mount(out / "mount.json", np.asarray(cfg.robot.flange_camera), robot_name=cfg.robot.name,
                               notes=f"the mount of jaxvs simulate --render (--mount {args.mount})")
        save_sidecar(out / "camera_raw.mkv", target=args.target or "discs", fps=1.0 / float(cfg.dt), frames=traj.n_steps,
                     camera=out / "camera.json", joints=out / "trace.npz", mount=mount, robot_name=cfg.robot.name,
                     source="jaxvs simulate --render")
    metrics = run_metrics(trace, gains, cfg.dt, controller=cfg.controller)
    mode = "rendered" if args.render else "analytic"
    atomic_write_json(out / "metrics.json", jsonable({
        "scenario": args.scenario, "gains": source, "controller": name, **dict(settings, **({"law": args.law} if args.law else {})),
        "seed": args.seed,
        "mode": mode, "resolution": [width, height], "metrics": jax.device_get(metrics)}))
    title = f"{args.scenario}, {label}" + (" (rendered images)" if args.render else "")
    plots.plot_surface_control_vdot(trace, cfg.dt, out / "surface_control_vdot.png", eps=getattr(gains, "eps", None), title=title)
    plots.plot_pose(trace, cfg.dt, out / "pose.png", desired=cfg.desired_pose, title=f"{title}: relative pose")
    plots.plot_feature_paths(trace, cfg, out / "features.png", title=f"{title}: the markers in the image")
    plots.plot_paths_3d(trace, cfg, traj.world_poses, out / "paths_3d.png", title=f"{title}: camera and target")
    plots.plot_joints(trace, cfg.robot, float(cfg.dt), out / "joints.png", title=f"{title}: joints and their limits")
    final = np.asarray(metrics["final_error"])
    print(f"{args.scenario} ({label}, {source}, {mode} camera {width}x{height}): final |e| x {final[0]:.2f} "
          f"y {final[1]:.2f} z {final[2]:.2f} cm, A {final[3]:.2f} B {final[4]:.2f} deg")
    if args.render:
        _print_mode_table(analytic, trace)
    written = ["trace.npz", "metrics.json", "surface_control_vdot.png", "pose.png", "features.png", "paths_3d.png",
               "joints.png"] + (
        ["frames.png", str(video), "camera_raw.mkv", "camera_raw.json (jaxvs servo reads it)", "camera.json"]
        if args.render else [])
    print(f"wrote {out}/: " + ", ".join(written))
    return 0


def _print_mode_table(analytic, rendered):
    """Final true error and estimation error of the analytic and the rendered loop (same run)."""
    import numpy as np

    from ..sim.metrics import REPORT_SCALE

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

    from ..sim.metrics import REPORT_SCALE
    from ..vision import SceneRenderer, VideoWriter, draw_overlay, rollout_rendered

    cam = cfg.estimator.camera
    video_path = Path(args.video) if args.video else out / "camera.mp4"
    raw_path = out / "camera_raw.mkv"
    target = render_target(args.target)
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
        e = np.asarray(rec.e_est) * REPORT_SCALE
        text = f"t {k * cfg.dt:5.2f} s  e x {e[0]:+.1f} y {e[1]:+.1f} z {e[2]:+.1f} cm  A {e[3]:+.1f} B {e[4]:+.1f} deg"
        frame = draw_overlay(image, det, cam, cfg.estimator.points_obj, rec.est_pose, text=text)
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


def render_target(name):
    """The printed target for --target (None: the colour discs)."""
    if name in (None, "discs"):
        return None
    from ..vision import ArucoTarget

    return ArucoTarget(dictionary=APRILTAG_DICTIONARY) if name == "apriltag" else ArucoTarget()


#: The AprilTag family ``--target apriltag`` prints (cv2.aruco's name).
APRILTAG_DICTIONARY = "DICT_APRILTAG_36h11"


def _write_stills(path, frames):
    """Camera frames (RGB) side by side, 2 per row, as one PNG (atomic)."""
    import cv2
    import numpy as np

    from ..files import atomic_write_bytes

    if len(frames) % 2:
        frames = frames + [np.zeros_like(frames[0])]
    rows = [np.hstack(frames[i:i + 2]) for i in range(0, len(frames), 2)]
    ok, png = cv2.imencode(".png", np.ascontiguousarray(np.vstack(rows)[:, :, ::-1]))
    if ok:
        atomic_write_bytes(path, png.tobytes())

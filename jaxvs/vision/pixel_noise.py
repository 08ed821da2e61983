"""Pixel-noise calibration: how far the features extracted from rendered
images fall from the analytic projection, over many poses.

[`measure_pixel_error`][jaxvs.vision.pixel_noise.measure_pixel_error] renders the target at random relative poses in the
camera's working range, extracts the markers and compares them with
[`jaxvs.camera.project`][jaxvs.camera.project] -- the error distribution, its bias and its
dependence on distance are what the analytic model's Gaussian pixel noise
(``jaxvs.camera.DEFAULT_PIXEL_SIGMA``) stands for. ``python -m
benchmarks.pixel_noise`` writes the JSON and the figure the README shows.
"""

from __future__ import annotations

import numpy as np

from .. import camera as camera_mod
from .. import geometry
from .._validate import check_int
from .features import detect_markers
from .render import SceneRenderer

__all__ = ["WORKING_DEPTH", "random_relative_poses", "measure_pixel_error", "summarize_pixel_error", "plot_pixel_error"]


def random_relative_poses(camera, points_obj, n: int, *, seed: int = 0, z_range=(0.12, 0.6),
                          max_in_plane_deg: float = 60.0, max_tilt_deg: float = 35.0, margin_px: float = 12.0):
    """n relative poses (n, 6) [m, rad]: depth uniform in ``z_range``, in-plane
    angle (roll, about the optical axis) within +-max_in_plane_deg, the two
    tilts within +-max_tilt_deg, lateral offset uniform over the positions that
    keep every marker ``margin_px`` inside the image."""
    import jax.numpy as jnp

    check_int("n", n, minimum=1)
    rng = np.random.default_rng(seed)
    f = min(abs(float(camera.fx)), abs(float(camera.fy)))
    out = []
    pts = jnp.asarray(points_obj, jnp.float32)
    while len(out) < n:
        z = rng.uniform(*z_range)
        half_w, half_h = camera.width / 2.0 / f * z, camera.height / 2.0 / f * z
        angles = np.deg2rad([rng.uniform(-max_in_plane_deg, max_in_plane_deg),
                             rng.uniform(-max_tilt_deg, max_tilt_deg), rng.uniform(-max_tilt_deg, max_tilt_deg)])
        pose = np.array([rng.uniform(-half_w, half_w), rng.uniform(-half_h, half_h), z, *angles])
        px, vis = camera_mod.project(camera, jnp.asarray(pose, jnp.float32), pts)
        px = np.asarray(px)
        inside = (px[:, 0] > margin_px) & (px[:, 0] < camera.width - margin_px) & (px[:, 1] > margin_px) & (px[:, 1] < camera.height - margin_px)
        if bool(np.all(vis)) and bool(np.all(inside)):
            out.append(pose)
    return np.stack(out)


def measure_pixel_error(camera=None, points_obj=None, *, n_poses: int = 200, seed: int = 0, renderer=None, target=None,
                        **pose_kwargs):
    """Render + extract at ``n_poses`` random poses; compare with the analytic projection.
    ``target``: a printed target ([`jaxvs.vision.ArucoTarget`][jaxvs.vision.targets.ArucoTarget]) instead of
    the colour discs at ``points_obj``; its own detector extracts the points.

    Returns a dict of arrays: poses (P, 6); error (P, n, 2) [px] = extracted -
    projected (NaN where not detected); depth (P, n) [m] of each marker;
    area (P, n) [px]; detected (P, n)."""
    import jax.numpy as jnp

    camera = camera_mod.paper_camera() if camera is None else camera
    if target is not None:
        if points_obj is not None:
            raise ValueError("pass points_obj or target, not both")
        points_obj = target.points_obj
    points_obj = np.asarray(camera_mod.default_target() if points_obj is None else points_obj, np.float64)
    poses = random_relative_poses(camera, points_obj, n_poses, seed=seed, **pose_kwargs)
    own = renderer is None
    if own:
        renderer = SceneRenderer(camera, seed=seed, **({"target": target} if target is not None else {"target_points": points_obj}))
    detector = None if target is None else target.detector()
    n = points_obj.shape[0]
    error = np.full((n_poses, n, 2), np.nan)
    depth, area, detected = np.zeros((n_poses, n)), np.zeros((n_poses, n)), np.zeros((n_poses, n), bool)
    try:
        for i, pose in enumerate(poses):
            image = renderer.render_relative(pose)
            det = detect_markers(image, n, camera) if target is None else target.detect(image, camera, detector=detector)
            px, _ = camera_mod.project(camera, jnp.asarray(pose, jnp.float32), jnp.asarray(points_obj, jnp.float32))
            error[i] = det.pixels - np.asarray(px, np.float64)
            detected[i], area[i] = det.visible, det.area
            T = geometry.pose_to_transform(np.asarray(pose, np.float32))
            depth[i] = np.asarray(geometry.transform_points(T, np.asarray(points_obj, np.float32)))[:, 2]
    finally:
        if own:
            renderer.close()
    return dict(poses=poses, error=error, depth=depth, area=area, detected=detected)


#: The depths [m] the servo works at: the 18 cm desired pose to the 28 cm Exp. I start.
WORKING_DEPTH = (0.15, 0.30)


def summarize_pixel_error(result, depth_bins=(0.12, 0.15, 0.2, 0.3, 0.45, 0.6), working_depth=WORKING_DEPTH) -> dict:
    """RMS, bias, robust spread and percentiles of the per-coordinate error,
    the RMS per depth bin [m] and over ``working_depth`` (``working_rms_px``)."""
    err = np.asarray(result["error"])
    ok = np.asarray(result["detected"])
    e = err[ok]  # (m, 2)
    radial = np.hypot(e[:, 0], e[:, 1])
    depth = np.asarray(result["depth"])[ok]
    bins = []
    for lo, hi in zip(depth_bins[:-1], depth_bins[1:]):
        sel = (depth >= lo) & (depth < hi)
        if sel.any():
            bins.append({"depth_m": [lo, hi], "features": int(sel.sum()),
                         "rms_px": float(np.sqrt(np.mean(e[sel] ** 2))),
                         "bias_px": np.mean(e[sel], 0).tolist()})
    work = (depth >= working_depth[0]) & (depth <= working_depth[1])
    return {
        "poses": int(err.shape[0]),
        "working_depth_m": list(working_depth),
        "working_rms_px": float(np.sqrt(np.mean(e[work] ** 2))) if work.any() else float("nan"),
        "features": int(ok.sum()),
        "detected_fraction": float(ok.mean()),
        "rms_px": float(np.sqrt(np.mean(e ** 2))),
        "rms_u_px": float(np.sqrt(np.mean(e[:, 0] ** 2))),
        "rms_v_px": float(np.sqrt(np.mean(e[:, 1] ** 2))),
        "bias_px": np.mean(e, 0).tolist(),
        "std_px": np.std(e, 0).tolist(),
        "robust_sigma_px": float(1.4826 * np.median(np.abs(e - np.median(e, 0)))),
        "max_abs_px": float(np.max(np.abs(e))),
        "radial_p50_p95_p99_px": np.percentile(radial, [50, 95, 99]).tolist(),
        "by_depth": bins,
    }


def plot_pixel_error(result, path, *, sigma_model: float | None = None, title: str = ""):
    """Histogram of the per-coordinate error (with the model's Gaussian) and
    the error against marker depth."""
    from ..files import new_figure
    from ..plots import finish_figure  # grid, title, atomic write

    ok = np.asarray(result["detected"])
    e = np.asarray(result["error"])[ok]
    depth = np.asarray(result["depth"])[ok]
    fig, (a, b) = new_figure(1, 2, figsize=(11, 4))
    lim = max(float(np.percentile(np.abs(e), 99.5)) * 1.3, 3.0 * (sigma_model or 0.0), 1e-3)
    bins = np.linspace(-lim, lim, 61)
    a.hist(e[:, 0], bins, alpha=0.6, density=True, label="u")
    a.hist(e[:, 1], bins, alpha=0.6, density=True, label="v")
    if sigma_model:
        x = np.linspace(-lim, lim, 400)
        a.plot(x, np.exp(-0.5 * (x / sigma_model) ** 2) / (sigma_model * np.sqrt(2 * np.pi)), "k--", lw=1,
               label=f"analytic model, sigma {sigma_model:g} px")
    a.set_xlabel("extracted - projected [px]")
    a.set_ylabel("density")
    a.legend(fontsize=8)
    b.scatter(depth * 100, np.hypot(e[:, 0], e[:, 1]), s=4, alpha=0.5)
    b.set_xlabel("marker depth [cm]")
    b.set_ylabel("|error| [px]")
    return finish_figure(fig, (a, b), path, title)

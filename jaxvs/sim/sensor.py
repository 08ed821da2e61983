"""The simulated camera: markers projected through the real (faulty) camera,
pixel noise, outliers, occlusions and dropped frames.

The estimator and controller use the model camera; [`Faults`][jaxvs.sim.sensor.Faults] say how
the real one differs from it (calibration and hand-eye errors) and what
goes wrong in detection. [`observe`][jaxvs.sim.sensor.observe] is step 2 of the loop.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import _random
from .. import camera as camera_mod
from .. import geometry
from .._pytree import pytree_dataclass
from .._validate import is_concrete

__all__ = ["Faults", "observe", "true_camera"]


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class Faults:
    """Faults and model mismatch of the simulated camera (all data fields, so
    a batch of fault levels is a vmap over this pytree; the defaults are no fault).

    outlier_prob: per marker and frame, probability that the detected pixel
    jumps by a uniform ``outlier_min_px``..``outlier_max_px`` in a random
    direction (a wrong blob). occlusion_start / occlusion_length [frames],
    occluded_markers: the first ``occluded_markers`` markers are hidden for
    that stretch (all of them: a burst of lost frames). focal_error: the
    real fx, fy are (1 + focal_error) times the model's (calibration error);
    mount_error (6,) [m, rad]: the real camera sits at this pose (x, y, z,
    roll, pitch, yaw) in the modelled camera frame (hand-eye error). The
    estimator and controller keep using the model. pixel_noise_scale: the
    real camera's white pixel noise is this times ``SimConfig.pixel_sigma``
    (the estimator keeps assuming its own R). latency [frames]: extra
    delay of the real robot's command path, on top of
    ``SimConfig.latency`` (data, so runs of one batch may differ; at most
    ``SimConfig.max_fault_latency``, which sizes the command queue);
    servo_lag_scale: the real arm's servo time constant is this times
    ``SimConfig.servo_time_constant`` (a slower or faster drive). A plain pytree (checks
    run when user code builds one, not on tree operations): a batch stacks
    one value per run on every field (mount_error (B, 6)) and is vmapped over."""

    outlier_prob: jax.Array | float = 0.0
    outlier_min_px: jax.Array | float = 20.0
    outlier_max_px: jax.Array | float = 100.0
    occlusion_start: jax.Array | int = 0
    occlusion_length: jax.Array | int = 0
    occluded_markers: jax.Array | int = 0
    focal_error: jax.Array | float = 0.0
    mount_error: jax.Array = dataclasses.field(default_factory=lambda: np.zeros(6, np.float32))
    pixel_noise_scale: jax.Array | float = 1.0
    latency: jax.Array | int = 0
    servo_lag_scale: jax.Array | float = 1.0

    def __post_init__(self):
        checks = (("outlier_prob", 0.0, 1.0), ("outlier_min_px", 0.0, None), ("outlier_max_px", 0.0, None),
                  ("occlusion_start", 0, None), ("occlusion_length", 0, None), ("occluded_markers", 0, None),
                  ("focal_error", -0.5, 0.5), ("pixel_noise_scale", 0.0, 100.0), ("latency", 0, 10),
                  ("servo_lag_scale", 0.0, 20.0))
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not is_concrete(v):
                continue
            arr = np.asarray(v, dtype=float)
            if not np.all(np.isfinite(arr)) or np.any(arr < lo) or (hi is not None and np.any(arr > hi)):
                raise ValueError(f"Faults.{name} must be finite and in [{lo}, {hi if hi is not None else 'inf'}] "
                                 f"(a scalar, or one value per run of a batch), got {v!r}")
        if (is_concrete(self.outlier_min_px) and is_concrete(self.outlier_max_px)
                and np.any(np.asarray(self.outlier_max_px, float) < np.asarray(self.outlier_min_px, float))):
            raise ValueError("Faults.outlier_max_px must be >= outlier_min_px")
        if is_concrete(self.latency) and not np.all(np.asarray(self.latency) == np.round(np.asarray(self.latency, float))):
            raise ValueError(f"Faults.latency must be a whole number of frames, got {self.latency!r}")
        if is_concrete(self.mount_error):
            if np.shape(self.mount_error)[-1:] != (6,):
                raise ValueError(f"Faults.mount_error must have shape (6,) or (B, 6), got {np.shape(self.mount_error)}")
            if not np.all(np.isfinite(np.asarray(self.mount_error, float))):
                raise ValueError("Faults.mount_error must be finite")


def true_camera(camera, faults: Faults):
    """The real camera: the model's fx, fy scaled by (1 + focal_error)."""
    scale = 1.0 + jnp.asarray(faults.focal_error)
    return dataclasses.replace(camera, fx=camera.fx * scale, fy=camera.fy * scale)


def observe(camera, points_obj, faults: Faults, pixel_sigma, frame_drop_prob, rel_pose, key, *, drop: bool = True, k=0):
    """Pixels (n, 2) and visibility (n,) of the markers ``points_obj`` seen by
    the real camera (``camera`` + ``faults``) when the modelled camera sees the
    target at ``rel_pose`` (6,); frame index ``k`` (for occlusion bursts).
    ``drop=False``: a clean detection (no drop, no outlier: the cold start)."""
    k_noise, k_drop = jax.random.split(key)
    k_out, k_mag, k_dir = jax.random.split(jax.random.fold_in(key, 1), 3)  # fault draws: the noise stream is unchanged
    f = faults
    T_real = geometry.pose_to_transform(jnp.asarray(f.mount_error, rel_pose.dtype))  # real camera in model camera
    T_rel = geometry.invert(T_real) @ geometry.pose_to_transform(rel_pose)
    pixels, visible = camera_mod.project_points(true_camera(camera, f), geometry.transform_points(T_rel, points_obj))
    pixels = pixels + (pixel_sigma * f.pixel_noise_scale) * _random.normal(k_noise, pixels.shape, pixels.dtype)
    n = pixels.shape[0]
    if not drop:
        return pixels, visible
    jump = _random.uniform(k_out, (n,), pixels.dtype) < f.outlier_prob
    mag = _random.uniform(k_mag, (n,), pixels.dtype, f.outlier_min_px, f.outlier_max_px)
    ang = _random.uniform(k_dir, (n,), pixels.dtype, 0.0, 2 * np.pi)
    pixels = pixels + jnp.where(jump, mag, 0.0)[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
    occluded = (k >= f.occlusion_start) & (k < f.occlusion_start + f.occlusion_length) & (jnp.arange(n) < f.occluded_markers)
    visible = visible & ~occluded
    dropped = _random.uniform(k_drop, (), pixels.dtype) < frame_drop_prob
    return pixels, visible & ~dropped

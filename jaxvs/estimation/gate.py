"""The frame gate: features and poses the target cannot produce never reach the filter.

One check for every frame, the same in the simulated loop and in the servo
runtime ([`jaxvs.estimation.cascade.step`][jaxvs.estimation.cascade.step] calls it). A frame it refuses
counts as lost: the Kalman filter only predicts, the safe stop takes over
after ``SimConfig.stop_after_lost`` frames, and the runtime commands zero at
once, with the reason (`REASONS`).

Before the UKO: a marker outside the image (by more than ``image_margin``
of its size) cannot have been detected there, so the frame is refused (a
marker that is not finite is one not seen). Then the visible markers,
together ([`feature_code`][jaxvs.estimation.gate.feature_code]): every triangle of three
of them must have an area of at least ``min_triangle_area`` px² and a shape
(area over its longest side squared) of at least ``min_foreshortening``
times the target's own (coincident or collinear features: a view within
about 87° of edge-on is refused), and, for a planar target, its orientation
in the image must be the one the target's layout gives (markers swapped or
seen mirrored).

After the UKO ([`pose_code`][jaxvs.estimation.gate.pose_code]): every marker must lie at least
``min_depth`` in front of the camera (a pose behind the camera), the
reprojection residual's RMS must stay below ``max_residual_sigmas`` times the
assumed pixel noise (and ``min_residual_px``), which a layout other than the
target's (a quad that is no square in any view) cannot meet, and the pose
must not jump from the filter's prediction by more than the target can move
in one frame (``max_speed``, ``max_angular_speed``, plus ``jump_slack``
for the estimate's own noise). The jump is not checked in the frame after a
loss (the prediction is stale), as the per-marker outlier gate is not.

The thresholds are far outside what a real view gives: on the clean,
mismatched, occluded and dropped-frame runs of ``tests/test_gate.py`` the
gated loop gives the ungated loop's numbers bit for bit. What it does
refuse on real views is a UKO pass that ended unconverged: an estimator
told much less pixel noise than the images have (0.12 px) sometimes ends
one 12 px of residual and 12 deg off (``tests/test_closed_loop.py``). After
a refused frame the cascade starts the next UKO from the frame's own
cold-start guess (``EstimatorState.refused``), so a wrong prediction cannot
keep it refusing.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax.numpy as jnp
import numpy as np

from .. import camera as camera_mod
from ..geometry import pose_to_transform, transform_points, wrap_angle

__all__ = ["FrameGate", "REASONS", "ACCEPTED", "TOO_FEW_FEATURES", "OUTSIDE_IMAGE", "DEGENERATE", "WRONG_LAYOUT",
           "BEHIND_CAMERA", "RESIDUAL", "JUMP", "NON_FINITE_ESTIMATE", "NON_FINITE_COMMAND", "PARTIAL_INCONSISTENT",
           "REFUSED", "PARTIAL_CHI2_6DOF",
           "in_image", "feature_code", "pose_code", "reason"]

#: Why a frame was not used (``Estimate.rejected`` / ``Trace.rejected`` hold the index).
REASONS = (
    "accepted",
    "too few features",
    "features outside the image",
    "coincident or collinear features",
    "features not in the target's layout (swapped or mirrored)",
    "pose behind the camera",
    "reprojection residual far above the pixel noise",
    "pose jump beyond the target's motion",
    "non-finite estimate",
    "non-finite command",
    "a partial view far from the prediction",
)
(ACCEPTED, TOO_FEW_FEATURES, OUTSIDE_IMAGE, DEGENERATE, WRONG_LAYOUT, BEHIND_CAMERA, RESIDUAL, JUMP,
 NON_FINITE_ESTIMATE, NON_FINITE_COMMAND, PARTIAL_INCONSISTENT) = range(len(REASONS))
#: The codes of frames refused as impossible (the runtime's "rejected"; too
#: few features is an ordinary loss, "target lost").
REFUSED = (OUTSIDE_IMAGE, DEGENERATE, WRONG_LAYOUT, BEHIND_CAMERA, RESIDUAL, JUMP, NON_FINITE_ESTIMATE, NON_FINITE_COMMAND,
           PARTIAL_INCONSISTENT)
#: chi-square 6-dof quantile at p = 1 - 1e-6: a pose from fewer markers
#: than the target has (three fit any pose) whose squared Mahalanobis
#: distance from the KF prediction, under the prediction's and the pose's
#: covariance, is above it is refused (`pose_code`).
PARTIAL_CHI2_6DOF = 33.1

#: Triangles whose object-side area is below this fraction of the largest
#: are not checked (three nearly collinear markers of the target itself).
_MIN_OBJECT_AREA_FRACTION = 1e-3
#: Targets of up to this many markers have every triangle checked; larger
#: ones n spread triangles (i, i + n/3, i + 2n/3).
_ALL_TRIANGLES_UP_TO = 8


def reason(code) -> str:
    """The text of a gate code (`REASONS`)."""
    return REASONS[int(code)]


@dataclasses.dataclass(frozen=True)
class FrameGate:
    """Thresholds of the frame gate (static; see the module docstring).

    enabled: False gives the estimator without the gate. image_margin: a
    marker may lie this fraction of the image's width / height outside it
    (noise at the border) before it is dropped. min_triangle_area [px²],
    min_foreshortening: the smallest triangle area and shape (against the
    target's own) accepted. min_depth [m]: every marker in front of the
    camera by this much. max_residual_sigmas, min_residual_px: the largest
    reprojection RMS, max(max_residual_sigmas x assumed pixel sigma,
    min_residual_px) [px], checked with 4 or more markers (3 fit any view).
    max_speed [m/s], max_angular_speed [rad/s], jump_slack (m, rad): the
    largest change from the last accepted pose in one frame, speed x dt +
    slack (each frame since in which the target was not seen adds speed x
    dt: it may have moved unseen). refused_speed [m/s],
    refused_angular_speed [rad/s]: what each frame since that the gate
    refused adds (the target was seen, where it cannot be: a lie that
    holds stays refused for (its size - slack) / this speed; a real motion
    during a refused stretch is re-acquired once it comes back within it)."""

    enabled: bool = True
    image_margin: float = 0.02
    min_triangle_area: float = 1.0
    min_foreshortening: float = 0.05
    min_depth: float = camera_mod.DEFAULT_Z_MIN
    max_residual_sigmas: float = 25.0
    min_residual_px: float = 5.0
    max_speed: float = 1.2
    max_angular_speed: float = 2.0 * np.pi
    jump_slack: tuple = (0.02, 0.2)
    refused_speed: float = 0.005
    refused_angular_speed: float = np.deg2rad(2.5)

    def __post_init__(self):
        for name in ("image_margin", "min_triangle_area", "min_foreshortening", "min_depth", "max_residual_sigmas",
                     "min_residual_px", "max_speed", "max_angular_speed", "refused_speed", "refused_angular_speed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"frame_gate.{name} must be a finite number >= 0, got {v!r}")
        s = self.jump_slack
        if not (isinstance(s, tuple) and len(s) == 2 and all(isinstance(x, (int, float)) and np.isfinite(x) and x >= 0 for x in s)):
            raise ValueError(f"frame_gate.jump_slack must be (metres, radians) >= 0, got {s!r}")


def in_image(gate: FrameGate, camera, pixels):
    """(n,) bool: markers inside the image, with the gate's margin."""
    mw, mh = gate.image_margin * camera.width, gate.image_margin * camera.height
    u, v = pixels[:, 0], pixels[:, 1]
    return (u >= -mw) & (u <= camera.width + mw) & (v >= -mh) & (v <= camera.height + mh)


def _triangles(n: int) -> np.ndarray:
    """(m, 3) marker indices of the triangles the gate checks."""
    if n <= _ALL_TRIANGLES_UP_TO:
        return np.array(list(itertools.combinations(range(n), 3)), np.int32).reshape(-1, 3)
    i = np.arange(n)
    return np.stack([i, (i + n // 3) % n, (i + 2 * n // 3) % n], -1).astype(np.int32)


def _signed_area(p, tri):
    a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    ab, ac = b - a, c - a
    area = 0.5 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    sides = jnp.stack([jnp.sum(ab * ab, -1), jnp.sum(ac * ac, -1), jnp.sum((c - b) ** 2, -1)], -1)
    return area, jnp.max(sides, -1)


def feature_code(gate: FrameGate, camera, points_obj, pixels, visible, planar: bool):
    """The gate's verdict on the visible markers' layout (int32): ACCEPTED,
    DEGENERATE (a triangle too small or too thin) or WRONG_LAYOUT (a planar
    target's triangle turned the other way). Fewer than 3 visible: ACCEPTED
    (the cascade counts them)."""
    n = np.shape(points_obj)[0]
    tri = _triangles(n)
    dtype = pixels.dtype
    p = jnp.where(visible[:, None], pixels, 0.0)
    area, side = _signed_area(p, tri)
    seen = visible[tri[:, 0]] & visible[tri[:, 1]] & visible[tri[:, 2]]
    tiny = jnp.finfo(dtype).tiny
    if planar:
        area_obj, side_obj = _signed_area(jnp.asarray(points_obj, dtype)[:, :2], tri)
        counted = seen & (jnp.abs(area_obj) >= _MIN_OBJECT_AREA_FRACTION * jnp.max(jnp.abs(area_obj)))
        shape_obj = jnp.abs(area_obj) / jnp.maximum(side_obj, tiny)
        thin = (jnp.abs(area) < gate.min_triangle_area) | (
            jnp.abs(area) < gate.min_foreshortening * shape_obj * jnp.maximum(side, tiny))
        degenerate = jnp.any(counted & thin)
        # The image of a plane seen from its front keeps each triangle's
        # orientation, times the signs of fx and fy (the paper camera's are
        # both negative).
        expected = jnp.sign(area_obj) * jnp.sign(jnp.asarray(camera.fx, dtype) * jnp.asarray(camera.fy, dtype))
        wrong = jnp.any(counted & ~thin & (jnp.sign(area) != expected))
    else:  # a 3-D target may show any three markers collinear; the set as a whole may not be
        largest = jnp.max(jnp.where(seen, jnp.abs(area), 0.0))
        degenerate = jnp.any(seen) & (largest < gate.min_triangle_area)
        wrong = jnp.asarray(False)
    return jnp.where(degenerate, DEGENERATE, jnp.where(wrong, WRONG_LAYOUT, ACCEPTED)).astype(jnp.int32)


def pose_code(gate: FrameGate, camera, points_obj, pixels, visible, pose, pixel_sigma, reference, check_jump, dt,
              unseen=0, refused=0, consistency=None):
    """The gate's verdict on the UKO's pose (6,) for the frame's pixels (int32):
    ACCEPTED, NON_FINITE_ESTIMATE, BEHIND_CAMERA, RESIDUAL, JUMP (from the
    ``reference`` pose (6,), the last accepted one, when ``check_jump``: by
    more than the target's top speed over the frame interval ``dt`` [s]
    and the ``unseen`` frames since in which it was not seen, plus the
    refused speed over the ``refused`` frames since, plus the slack) or
    PARTIAL_INCONSISTENT (``consistency``: the squared Mahalanobis distance
    of the pose from the KF prediction, given for a view of fewer markers
    than the target has, above `PARTIAL_CHI2_6DOF`)."""
    dtype = pose.dtype
    finite = jnp.all(jnp.isfinite(pose))
    safe = jnp.where(finite, pose, jnp.asarray([0, 0, 1, 0, 0, 0], dtype))
    pts = transform_points(pose_to_transform(safe), jnp.asarray(points_obj, dtype))
    behind = jnp.any(pts[:, 2] < gate.min_depth)
    proj, _ = camera_mod.project_points(camera, pts)
    r2 = jnp.where(visible, jnp.sum((jnp.where(visible[:, None], pixels, 0.0) - proj) ** 2, -1), 0.0)
    n_vis = jnp.sum(visible)
    rms = jnp.sqrt(jnp.sum(r2) / jnp.maximum(2 * n_vis, 1))
    limit = jnp.maximum(gate.max_residual_sigmas * jnp.asarray(pixel_sigma, dtype), gate.min_residual_px)
    residual = (n_vis >= 4) & ~(rms <= limit)
    d = safe - reference
    step_t = jnp.sqrt(jnp.sum(d[:3] ** 2))
    step_r = jnp.sqrt(jnp.sum(wrap_angle(d[3:6]) ** 2))
    seen_for = (1 + jnp.asarray(unseen, dtype)) * dt  # the frame itself, and those that did not see the target
    refused_for = jnp.asarray(refused, dtype) * dt
    jump = check_jump & ~(
        (step_t <= gate.max_speed * seen_for + gate.refused_speed * refused_for + gate.jump_slack[0])
        & (step_r <= gate.max_angular_speed * seen_for + gate.refused_angular_speed * refused_for + gate.jump_slack[1]))
    code = jnp.where(jump, JUMP, ACCEPTED)
    if consistency is not None:
        code = jnp.where(~(consistency <= PARTIAL_CHI2_6DOF), PARTIAL_INCONSISTENT, code)
    code = jnp.where(residual, RESIDUAL, code)
    code = jnp.where(behind, BEHIND_CAMERA, code)
    return jnp.where(finite, code, NON_FINITE_ESTIMATE).astype(jnp.int32)

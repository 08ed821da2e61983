"""Hand-eye calibration: where the camera sits on the flange, from views of
a still board taken at several robot poses (OpenCV's ``cv2.calibrateHandEye``,
the AX = XB problem).

Per view: the board's pose in the camera (``cv2.solvePnP`` with the
calibrated camera) and the flange's pose in the robot base (the robot's
forward kinematics at the measured joints). The camera mount is what makes
the board's pose in the base the same in every view; the spread that is
left is the calibration's check. On 12 rendered views turning the waist
by up to 14 deg, the wrist pitch 18 deg and the roll 36 deg, it recovered a
mount 2-3 mm and 0.5-0.8 deg off to 0.28 mm / 0.07 deg (half those turns:
1.7 mm / 0.14 deg; tests/test_hand_eye.py). The robustness table (README) shows a
1 deg mount error moving the error band by about 3 mm at 18 cm, and no gain
removes it: this measures it instead.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

__all__ = ["HandEye", "calibrate_hand_eye", "MIN_HAND_EYE_VIEWS", "MIN_AXIS_SPREAD_DEG", "MIN_ROTATION_DEG"]

#: Fewest views with the board found (OpenCV needs 3; noise wants more).
MIN_HAND_EYE_VIEWS = 5
#: The motions between views must turn the flange by at least MIN_ROTATION_DEG
#: about axes spanning at least MIN_AXIS_SPREAD_DEG: rotations about one
#: axis only leave the mount's translation along it undetermined.
MIN_ROTATION_DEG = 2.0
MIN_AXIS_SPREAD_DEG = 10.0
_METHODS = {"tsai": "CALIB_HAND_EYE_TSAI", "park": "CALIB_HAND_EYE_PARK", "horaud": "CALIB_HAND_EYE_HORAUD",
            "andreff": "CALIB_HAND_EYE_ANDREFF", "daniilidis": "CALIB_HAND_EYE_DANIILIDIS"}


def _rotation_angle_deg(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


@dataclasses.dataclass(frozen=True)
class HandEye:
    """flange_camera (4, 4): the camera's pose in the flange frame (the
    robot description's ``flange_camera``); views / rejected: the images
    used and those where the board was not found; board_spread_mm /
    board_spread_deg: the largest deviation of the board's pose in the base
    over the views from their mean (a still board: the residual of the fit);
    axis_spread_deg: the largest angle between the rotation axes of the
    motions between views; method: OpenCV's solver."""

    flange_camera: np.ndarray
    views: list
    rejected: list
    board_spread_mm: float
    board_spread_deg: float
    axis_spread_deg: float
    method: str

    def mount_error(self, robot) -> np.ndarray:
        """(6,) [m, rad]: the calibrated camera's pose in the camera frame
        ``robot`` assumes (x, y, z, roll, pitch, yaw; ``jaxvs.sim.Faults.mount_error``)."""
        from ..geometry import transform_to_pose

        nominal = np.asarray(robot.flange_camera, np.float64)
        return np.asarray(transform_to_pose(np.linalg.inv(nominal) @ self.flange_camera), np.float64)

    def report(self, robot=None) -> dict:
        out = {"flange_camera": self.flange_camera.tolist(), "views": len(self.views), "view_names": list(self.views),
               "rejected": list(self.rejected), "board_spread_mm": self.board_spread_mm,
               "board_spread_deg": self.board_spread_deg, "axis_spread_deg": self.axis_spread_deg,
               "method": f"cv2.calibrateHandEye ({self.method})"}
        if robot is not None:
            out.update(robot_name=robot.name, mount_error=self.mount_error(robot).tolist())
        return out


def _flange_poses(joint_positions, robot):
    import jax

    from ..robot.kinematics import link_frames

    with jax.enable_x64(True):
        return [np.asarray(link_frames(np.asarray(q, np.float64), robot)[-2], np.float64) for q in joint_positions]


def calibrate_hand_eye(images, board, camera, joint_positions, *, robot=None, names=None, method: str = "park",
                       min_views: int = MIN_HAND_EYE_VIEWS) -> HandEye:
    """The camera mount from ``images`` of a still ``board`` (a
    [`Checkerboard`][jaxvs.vision.targets.Checkerboard] or [`CharucoBoard`][jaxvs.vision.targets.CharucoBoard])
    seen by ``camera`` (calibrated: a [`jaxvs.camera.Camera`][jaxvs.camera.Camera]) with the
    robot at ``joint_positions`` (one row (n_joints,) [m, rad] per image) of
    ``robot`` (default the RV-2AJ on its gantry). ``method``: one of
    tsai, park (default), horaud, andreff, daniilidis. ValueError when the
    inputs disagree, too few views show the board, or the motions do not
    turn the flange about two axes."""
    import cv2

    from ..robot.description import RV2AJ

    robot = RV2AJ if robot is None else robot
    images = list(images)
    q = np.asarray(joint_positions, np.float64)
    if q.ndim != 2 or q.shape != (len(images), robot.n_joints) or not np.all(np.isfinite(q)):
        raise ValueError(f"joints: expected {len(images)} rows (one per image) of {robot.n_joints} finite joint positions "
                         f"of {robot.name!r}, got shape {q.shape}")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {sorted(_METHODS)}, got {method!r}")
    names = [f"image {i}" for i in range(len(images))] if names is None else list(names)
    K = np.array([[float(camera.fx), 0.0, float(camera.cx) - 0.5], [0.0, float(camera.fy), float(camera.cy) - 0.5],
                  [0.0, 0.0, 1.0]])  # OpenCV's index coordinates: jaxvs' continuous pixels - 0.5
    dist = np.zeros(5) if camera.dist_coeffs is None else np.asarray(camera.dist_coeffs, np.float64)
    flange = _flange_poses(q, robot)
    used, rejected, T_fl, T_cb = [], [], [], []
    for name, image, T in zip(names, images, flange):
        found = board.detect(image)
        if found is None:
            rejected.append(name)
            continue
        ok, rvec, tvec = cv2.solvePnP(found[1].astype(np.float64), found[0].astype(np.float64), K, dist,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            rejected.append(f"{name} (no board pose)")
            continue
        T_b = np.eye(4)
        T_b[:3, :3], T_b[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        used.append(name)
        T_fl.append(T)
        T_cb.append(T_b)
    if len(used) < min_views:
        raise ValueError(f"images: the board ({board.spec()}) was found in {len(used)} of {len(images)} images; hand-eye "
                         f"calibration needs at least {min_views} views")
    axes = []
    for a, b in itertools.combinations(range(len(T_fl)), 2):
        R = T_fl[a][:3, :3].T @ T_fl[b][:3, :3]
        if _rotation_angle_deg(R) >= MIN_ROTATION_DEG:
            w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
            axes.append(T_fl[a][:3, :3] @ (w / np.linalg.norm(w)))  # in the base frame
    spread = 0.0
    for u, v in itertools.combinations(axes, 2):
        spread = max(spread, float(np.degrees(np.arccos(np.clip(abs(u @ v), 0.0, 1.0)))))
    if spread < MIN_AXIS_SPREAD_DEG:
        raise ValueError(f"joints: the flange turns by {MIN_ROTATION_DEG:g} deg or more about axes spanning {spread:.3g} deg "
                         f"between the views (at least {MIN_AXIS_SPREAD_DEG:g}): turn it about two different axes "
                         f"(e.g. the waist and the wrist pitch)")
    R_c2f, t_c2f = cv2.calibrateHandEye([T[:3, :3] for T in T_fl], [T[:3, 3] for T in T_fl],
                                        [T[:3, :3] for T in T_cb], [T[:3, 3] for T in T_cb],
                                        method=getattr(cv2, _METHODS[method]))
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R_c2f, np.asarray(t_c2f).ravel()
    boards = [F @ M @ B for F, B in zip(T_fl, T_cb)]  # the board in the base, per view
    mean_t = np.mean([T[:3, 3] for T in boards], 0)
    spread_mm = max(float(np.linalg.norm(T[:3, 3] - mean_t)) for T in boards) * 1e3
    U, _, Vt = np.linalg.svd(np.sum([T[:3, :3] for T in boards], 0))
    mean_R = U @ Vt
    spread_deg = max(_rotation_angle_deg(mean_R.T @ T[:3, :3]) for T in boards)
    return HandEye(flange_camera=M, views=used, rejected=rejected, board_spread_mm=spread_mm, board_spread_deg=spread_deg,
                   axis_spread_deg=spread, method=method)

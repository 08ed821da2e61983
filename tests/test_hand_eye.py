"""Hand-eye calibration on rendered views: a known camera mount (the
nominal one moved 2-3 mm and 0.5-0.8 deg) recovered from a still board seen
at random robot poses, through `jaxvs calibrate --hand-eye`."""

import json

import cv2
import jax
import numpy as np
import pytest

import jaxvs  # noqa: F401  (MUJOCO_GL before mujoco)
from jaxvs import camera as cam, camera_file
from jaxvs import cli, geometry, mount_file
from jaxvs.robot import RV2AJ
from jaxvs.robot.kinematics import link_frames
from jaxvs.vision import Checkerboard, SceneRenderer
from jaxvs.vision.handeye import calibrate_hand_eye

CAMERA = cam.Camera(fx=380.0, fy=376.0, cx=327.3, cy=236.1)
BOARD = Checkerboard(9, 6, 0.02)
MOUNT_ERROR = np.array([2e-3, -1.5e-3, 3e-3, np.radians(0.8), np.radians(-0.5), np.radians(0.6)])


def _views(n, seed=0):
    """(images, joints): the board still in the world, the robot at random
    poses about HOME that keep every corner 20 px inside the image."""
    with jax.enable_x64(True):
        true_mount = np.asarray(RV2AJ.flange_camera) @ np.asarray(geometry.pose_to_transform(MOUNT_ERROR))
        home = np.asarray(RV2AJ.home, np.float64)
        T_wc0 = np.asarray(link_frames(home, RV2AJ)[-2]) @ true_mount
        T_world_board = T_wc0 @ np.asarray(geometry.pose_to_transform(np.array([0.0, 0.0, 0.32, 0.0, 0.0, 0.0])))
        rng = np.random.default_rng(seed)
        # Measured over these 12 views: 0.28 mm / 0.07 deg (park); half these
        # turns gave 1.7 mm / 0.14 deg: the translation needs rotation.
        span = np.array([0.05, np.radians(14), np.radians(9), np.radians(9), np.radians(18), np.radians(36)])
        images, joints = [], []
        with SceneRenderer(CAMERA, target=BOARD, seed=seed) as r:
            while len(images) < n:
                q = home + rng.uniform(-1, 1, 6) * span
                T_wc = np.asarray(link_frames(q, RV2AJ)[-2]) @ true_mount
                rel = np.asarray(geometry.transform_to_pose(np.linalg.inv(T_wc) @ T_world_board))
                px, vis = cam.project(CAMERA, rel.astype(np.float32), BOARD.points_obj)
                px = np.asarray(px)
                if not (np.all(vis) and np.all((px > 20) & (px < np.array([CAMERA.width, CAMERA.height]) - 20))):
                    continue
                images.append(r.render_relative(rel))
                joints.append(q)
    return images, np.array(joints), true_mount


@pytest.fixture(scope="module")
def views():
    return _views(12)


def test_hand_eye_recovers_a_known_mount(views, tmp_path, capsys):
    images, joints, true_mount = views
    folder = tmp_path / "images"
    folder.mkdir()
    for i, im in enumerate(images):
        cv2.imwrite(str(folder / f"view{i:02d}.png"), im[:, :, ::-1])
    np.savetxt(tmp_path / "joints.csv", joints, delimiter=",", header="gantry,J1,J2,J3,J4,J5 [m, rad], one row per image")
    camera = camera_file.save_camera(tmp_path / "camera.json", CAMERA)
    out = tmp_path / "mount.json"
    argv = ["calibrate", "--hand-eye", "--images", str(folder), "--board", BOARD.spec(), "--camera", str(camera),
            "--joints", str(tmp_path / "joints.csv"), "--out", str(out)]
    assert cli.main(argv) == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    M = np.asarray(data["flange_camera"])
    err_t = np.linalg.norm(M[:3, 3] - true_mount[:3, 3])
    err_r = np.degrees(np.arccos(np.clip((np.trace(true_mount[:3, :3].T @ M[:3, :3]) - 1) / 2, -1, 1)))
    assert err_t < 1e-3 and err_r < 0.2, (err_t, err_r)
    np.testing.assert_allclose(data["mount_error"][:3], MOUNT_ERROR[:3], atol=1e-3)
    np.testing.assert_allclose(data["mount_error"][3:], MOUNT_ERROR[3:], atol=np.radians(0.2))
    assert data["calibration"]["board_spread_mm"] < 1.0 and data["calibration"]["views"] == 12 and data["robot_name"] == "rv2aj_gantry"
    assert "mount error" in capsys.readouterr().out
    # The file loads back as the robot's mount.
    assert np.allclose(mount_file.load_mount(out), M)


def test_hand_eye_refuses_motions_about_one_axis_and_bad_joints(views):
    images, joints, _ = views
    one_axis = np.tile(np.asarray(RV2AJ.home, np.float64), (len(images), 1))
    one_axis[:, 5] += np.linspace(-0.3, 0.3, len(images))  # the wrist roll only
    with pytest.raises(ValueError, match="about two different axes"):
        calibrate_hand_eye(images, BOARD, CAMERA, one_axis)
    with pytest.raises(ValueError, match="joints: expected 12 rows"):
        calibrate_hand_eye(images, BOARD, CAMERA, joints[:5])
    with pytest.raises(ValueError, match="at least 5 views"):
        calibrate_hand_eye([np.zeros((480, 640, 3), np.uint8)] * 6, BOARD, CAMERA, joints[:6])

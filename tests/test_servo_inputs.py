"""What the servo runtime is told besides the images: the camera's motion
(from the joints read back, and the latency), the video's sidecar
(`jaxvs.video_sidecar`) and the camera mount (`Servo(mount=)`)."""

import json

import jax
import numpy as np
import pytest

from jaxvs import camera as cam, camera_file
from jaxvs import io
from jaxvs.control import paper_gains
from jaxvs.runtime import Servo


def test_a_video_sidecar_round_trips_and_bad_ones_are_refused(tmp_path):
    from jaxvs.video_sidecar import read_sidecar, save_sidecar, sidecar_path

    video = tmp_path / "camera_raw.mkv"
    video.write_bytes(b"")
    assert read_sidecar(video) is None  # a video without one: the defaults
    camera = camera_file.save_camera(tmp_path / "camera.json", cam.paper_camera())
    np.savez(tmp_path / "trace.npz", q=np.zeros((3, 6)))
    path = save_sidecar(video, target="discs", fps=30.0, frames=3, camera=camera, joints=tmp_path / "trace.npz",
                        robot_name="rv2aj_gantry", source="a test")
    assert path == sidecar_path(video) == tmp_path / "camera_raw.json"
    data = read_sidecar(video)
    assert data["target"] == "discs" and data["camera"] == camera.resolve() and data["joints"] == (tmp_path / "trace.npz").resolve()
    stored = json.loads(path.read_text())
    assert stored["camera"] == "camera.json" and stored["schema"] == "jaxvs.video" and stored["schema_version"] == 1
    with pytest.raises(ValueError, match="not in the video's folder"):
        save_sidecar(video, target="discs", fps=30.0, frames=3, camera=tmp_path.parent / "elsewhere.json")
    with pytest.raises(ValueError, match="target must be one of"):
        save_sidecar(video, target="laser", fps=30.0, frames=3)
    for change, match in (({"target": "laser"}, "target must be one of"), ({"fps": 0}, "fps must be"),
                          ({"fps": float("nan")}, "non-finite number NaN"), ({"frames": -1}, "frames must be"),
                          ({"schema_version": 2}, "schema_version 2 is not supported"), ({"wat": 1}, "unknown keys"),
                          ({"camera": "../camera.json"}, "beside the sidecar"), ({"joints": "gone.npz"}, "not beside it"),
                          ({"schema": "jaxvs.gains"}, "schema must be")):
        path.write_text(json.dumps({**stored, **change}))
        with pytest.raises(ValueError, match=match):
            read_sidecar(video)


def test_servo_applies_a_mount_file_and_refuses_another_robots(tmp_path):
    from jaxvs.mount_file import save_mount
    from jaxvs.robot import RV2AJ
    from jaxvs.sim.task_limits import command_limits

    cmd = command_limits()
    gains = io.save_gains(tmp_path / "g.json", paper_gains("sat"), limits={"u_max": list(cmd.beta_max), "source": cmd.as_dict()})
    T = np.asarray(RV2AJ.flange_camera, np.float64).copy()
    T[:3, 3] += [0.002, -0.001, 0.003]  # a hand-eye calibration 2-3 mm off the nominal mount
    mount = save_mount(tmp_path / "mount.json", T, robot_name=RV2AJ.name)
    servo = Servo(str(gains), mount=str(mount))
    np.testing.assert_array_equal(np.asarray(servo.robot.flange_camera), T)
    np.testing.assert_array_equal(np.asarray(servo.config.robot.flange_camera), T)
    assert servo.robot.name == RV2AJ.name
    np.testing.assert_array_equal(np.asarray(Servo(str(gains), mount=T).robot.flange_camera), T)
    other = save_mount(tmp_path / "other.json", T, robot_name="ur5e")
    for bad, match in ((str(other), "measured on the robot 'ur5e'"), (str(tmp_path / "none.json"), "mount: mount file not found"),
                       (np.eye(3), "mount: flange_camera must be a finite 4x4"), (str(gains), "mount: invalid mount file")):
        with pytest.raises(ValueError, match=match):
            Servo(str(gains), mount=bad)
    with pytest.raises(ValueError, match="camera_motion must be one of"):
        Servo(str(gains), camera_motion="guessed")


@pytest.mark.slow
def test_runtime_compensates_a_known_latency():
    """A robot that runs each command two frames after it was sent,
    regulating to a still target 3-5 cm and 11 deg off. A servo that tells
    its filter the commanded motion and is not told the latency oscillates
    (the filter is told motion that has not happened yet: measured total
    variation of u 39, A still 2.6 deg off after 5 s); told the latency, it
    keeps the commands in flight, tells the filter the motion that really
    ran, acts on the estimate predicted to when its command runs, and
    converges smoothly (TV 0.3, all errors shrinking). The default servo,
    which tells its filter the motion the joints made, converges as
    smoothly without being told (TV 0.3). A real loop with an unknown delay
    is no replay: no warning in any."""
    import warnings

    from jaxvs import geometry
    from jaxvs.robot.kinematics import link_frames
    from jaxvs.sim.posture import relative_pose

    servo = Servo(paper_gains("sat"))
    robot, camera, points = servo.robot, servo.camera, servo.target.points_obj

    @jax.jit
    def plant(q, world):  # the camera's view of the still target at joints q: relative pose, pixels (NaN unseen)
        rel = relative_pose(link_frames(q, robot)[-1], world)
        px, vis = cam.project_points(camera, geometry.transform_points(geometry.pose_to_transform(rel), points))
        return rel, jax.numpy.where(vis[:, None], px, jax.numpy.nan)

    def run(latency, delay=2, motion="measured"):
        servo = Servo(paper_gains("sat"), latency=latency, camera_motion=motion)
        dt = float(servo.config.dt)
        q = np.asarray(robot.home, np.float64)
        T_wc = np.asarray(link_frames(np.asarray(q, np.float32), robot)[-1], np.float64)
        start = np.array([0.03, 0.02, 0.23, 0.2, 0.0, 0.0])  # the target 3, 2, 5 cm and 11 deg (A) off
        world = np.asarray(geometry.transform_to_pose(T_wc @ np.asarray(geometry.pose_to_transform(start))), np.float32)
        queue, errors, u = [np.zeros(6)] * delay, [], []
        for k in range(150):
            rel, px = (np.asarray(v, np.float64) for v in plant(np.asarray(q, np.float32), world))
            cmd = servo.update(px, q, k * dt)
            assert cmd.status == "tracking", (k, cmd.status, cmd.reason)
            queue.append(cmd.joint_velocities)
            q = q + queue.pop(0) * dt  # the command of `delay` frames ago runs now
            errors.append(np.abs(rel[:5] - [0.0, 0.0, 0.18, 0.0, 0.0]))
            u.append(cmd.u)
        return np.array(errors), float(np.abs(np.diff(np.array(u), axis=0)).sum())

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the replay check must not fire on a real loop
        plain, tv_plain = run(0.0, motion="commanded")
        comp, tv_comp = run(2 / 30, motion="commanded")
        measured, tv_measured = run(0.0)  # the default: the filter is told the joints' motion
    assert tv_plain > 20 and tv_comp < 2 and tv_measured < 2, (tv_plain, tv_comp, tv_measured)
    late = slice(90, None)  # the last 2 s
    band = np.asarray(servo.config.stop_band)
    for smooth in (comp, measured):
        # Each axis ends no worse than the uncompensated commanded reading, or inside the stop
        # condition's band, where the servo holds (STOP_BAND).
        assert np.all(smooth[late].max(0) <= np.maximum(plain[late].max(0), band))
        # That one's x and A still swing by cm and degrees in the last 2 s (B starts inside its band and is held).
        assert smooth[late, 0].max() < 0.005 < plain[late, 0].max() and smooth[late, 3].max() < 0.02 < plain[late, 3].max()
        assert np.all(smooth[-1] <= smooth[60] + 1e-4)  # still converging, no oscillation
    with pytest.raises(ValueError, match="latency must be in"):
        Servo(paper_gains("sat"), latency=1.0)

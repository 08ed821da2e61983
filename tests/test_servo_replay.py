"""The servo runtime replaying a video of the rendered loop (`jaxvs simulate
--render`, then `jaxvs servo --video`): the simulated commands back, the
servo log identified, interrupted replays, status and time-outs, and the
replay check."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import jaxvs  # noqa: F401  (MUJOCO_GL before mujoco)
from jaxvs import camera as cam, camera_file
from jaxvs import cli, io
from jaxvs.control import paper_gains
from jaxvs.identify import identify
from jaxvs.runtime import Servo
from jaxvs.servo_log import ServoLog


def test_servo_refuses_a_file_that_is_no_video_in_one_line_before_any_work(tmp_path, capsys):
    gains = io.save_gains(tmp_path / "table1.json", paper_gains("sat"))
    camera = camera_file.save_camera(tmp_path / "cam.json", cam.paper_camera())
    (tmp_path / "junk.mkv").write_bytes(b"not a video")
    out = tmp_path / "bad"
    argv = ["servo", "--video", str(tmp_path / "junk.mkv"), "--params", str(gains), "--camera", str(camera), "--allow-unlimited",
            "--out", str(out), "--quiet"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("jaxvs servo: error: --video") and len(err.splitlines()) == 1, err
    assert not out.exists() or not [p for p in out.iterdir() if not p.name.startswith(".jaxvs")]


@pytest.fixture(scope="module")
def rendered_run(tmp_path_factory):
    """`jaxvs simulate --render --target aruco --arm runtime` (Table 1 from
    a file, a 320x240 camera file with barrel distortion: rendered through
    the lens, estimated with the distorted model; the loop the runtime
    computes, the stop condition without a simulated servo or latency, so
    that the replays below give its commands): 1 s."""
    import dataclasses

    from jaxvs.sim.task_limits import command_limits

    root = tmp_path_factory.mktemp("servo")
    cmd = command_limits()  # the RV-2AJ's at HOME, as jaxvs tune records them
    gains = io.save_gains(root / "table1.json", paper_gains("sat"), limits={"u_max": list(cmd.beta_max), "source": cmd.as_dict()})
    lens = dataclasses.replace(cam.paper_camera(pixel_pitch=cam.PAPER_PIXEL_PITCH * 2, width=320, height=240),
                               dist_coeffs=np.array([-0.25, 0.07, 0.0, 0.0, 0.0]))
    camera = camera_file.save_camera(root / "cam320.json", lens)
    out = root / "sim"
    argv = ["simulate", "--render", "--target", "aruco", "--duration", "1", "--camera", str(camera), "--params", str(gains),
            "--arm", "runtime", "--quiet", "--out", str(out)]
    assert cli.main(argv) == 0
    trace = np.load(out / "trace.npz")
    err = np.abs(trace["est_pose"] - trace["true_relative"])[5:]
    assert np.max(err[:, :3]) < 4e-3 and np.max(err[:, 3:]) < 0.03  # the distorted model fits the lens: mm, not cm
    return root, gains, camera, out


@pytest.mark.slow
def test_servo_replay_of_the_rendered_video_gives_the_simulated_commands(rendered_run, tmp_path, capsys):
    """The lossless raw video replayed through `jaxvs servo` with the
    simulated joints: the runtime runs the loop's own compiled frame step on
    the same detections, so the commands are the simulated loop's, to the
    rounding of the joints' motion it is told (below)."""
    root, gains, camera, sim_out = rendered_run
    trace = np.load(sim_out / "trace.npz")
    out = tmp_path / "replay"
    # The video's sidecar (camera_raw.json) gives the target, the camera and the joints: no flag for them.
    argv = ["servo", "--video", str(sim_out / "camera_raw.mkv"), "--params", str(gains), "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    assert "from camera_raw.json: --target aruco --camera camera.json --joints trace.npz" in capsys.readouterr().err
    data = json.loads((out / "commands.json").read_text())
    assert data["target"] == "aruco" and Path(data["joints"]) == (sim_out / "trace.npz").resolve()
    assert data["frames"] == trace["u"].shape[0] == 30
    u = np.array([c["u"] for c in data["commands"]])
    qdot = np.array([c["joint_velocities"] for c in data["commands"]])
    # The filter is told the joints' motion, (q[k] - q[k-1]) / dt from the float32 trace, where the
    # simulated runtime arm told it the commanded rates: 2^-24 |q| per reading differenced over 1/30 s,
    # ~5e-6 rad/s (measured max |du| 3.6e-6).
    np.testing.assert_allclose(u, trace["u"], rtol=0, atol=2e-5)
    np.testing.assert_allclose(qdot, trace["qdot"], rtol=0, atol=2e-5)
    np.testing.assert_allclose(np.array([c["pose"] for c in data["commands"]]), trace["est_pose"], rtol=0, atol=2e-5)
    rows = (out / "commands.csv").read_text().splitlines()
    assert rows[0].startswith("frame,timestamp,status") and len(rows) == 31 and rows[1].split(",")[2] == "tracking"
    video = cv2.VideoCapture(str(out / "annotated.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 30
    # The servo log it wrote loads, holds what the servo saw and sent, and identification runs on it: the
    # replayed joints are the simulated runtime arm's, which runs each command at once (no latency, no lag).
    log = ServoLog.load(out / "servo_log.npz")
    assert log.n_frames == 30 and log.source == "jaxvs servo" and log.camera["width"] == 320
    np.testing.assert_allclose(log.joints, trace["q"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.commands, qdot, rtol=0, atol=1e-12)
    model = identify(log)
    assert model["latency"].identifiable and model["latency"].value == 0
    # The ideal arm: the lag gain 1 - exp(-T / tau) is 1 within the joints' float32 rounding, so tau's interval
    # starts at 0 (measured [0, 3.0] ms), too wide relative to its value 0 to be called identified.
    tau = model["servo_time_constant"]
    assert (not tau.identifiable and tau.reason.startswith("its 95 % interval [0, ")) or tau.value < 0.005, tau
    # Detections of rendered images err alike on consecutive frames of a slowly moving view (a deterministic
    # function of the image, not a fresh draw), so the residuals fail the whiteness check and sigma, like the
    # camera's parameters, is not called identified (before the check: 0.05-1 px, marked identifiable).
    sigma = model["pixel_sigma"]
    assert not sigma.identifiable and "not white" in sigma.reason, sigma
    # The chain as typed: jaxvs identify on that log, no flag beyond --out, gives the latency and the lag.
    assert cli.main(["identify", str(out / "servo_log.npz"), "--out", str(tmp_path / "model.json")]) == 0
    saved = json.loads((tmp_path / "model.json").read_text())
    assert "latency" in capsys.readouterr().out and saved["parameters"]["latency"]["value"] == 0
    assert saved["parameters"]["servo_time_constant"] == tau.as_dict()
    # Bad input: clear errors naming the argument, nothing written.
    bad = tmp_path / "bad"
    paper640 = camera_file.save_camera(tmp_path / "paper640.json", cam.paper_camera())
    cases = [(["--video", str(sim_out / "camera_raw.mkv"), "--params", str(gains), "--camera", str(paper640)],
              "--camera: the camera is 640x480"),
             (["--video", str(sim_out / "camera_raw.mkv"), "--params", str(gains), "--mount", str(gains)], "--mount"),
             (["--video", str(sim_out / "camera_raw.mkv"), "--params", str(gains), "--camera", str(camera), "--controller", "pbvs"],
              "--params"),
             (["--video", str(sim_out / "camera_raw.mkv"), "--params", str(gains), "--camera", str(camera), "--joints",
               str(sim_out / "metrics.json")], "--joints")]
    for extra, match in cases:
        assert cli.main(["servo", *extra, "--out", str(bad), "--quiet"]) == 2, extra
    assert not bad.exists() or not [p for p in bad.iterdir() if not p.name.startswith(".jaxvs")]


@pytest.mark.slow
def test_an_interrupted_or_crashed_replay_keeps_its_frames(rendered_run, tmp_path, monkeypatch, capsys):
    """Ctrl-C (or SIGTERM) in the 5th frame: the 4 frames before it are in
    commands.csv, commands.json and servo_log.npz, exit 130. A crash in the
    5th frame: the 4 are in commands.csv and the log's stream, which loads.
    A second run into the same --out is refused without --force."""
    from jaxvs.servo_log import ServoLog

    root, gains, camera, sim_out = rendered_run
    real = Servo.update
    argv = ["servo", "--video", str(sim_out / "camera_raw.mkv"), "--params", str(gains), "--camera", str(camera), "--quiet"]
    for exc, code in ((KeyboardInterrupt, 130), (RuntimeError, None)):
        calls = []

        def stop_at_5(self, *a, **k):
            calls.append(1)
            if len(calls) == 5:
                raise exc("stop")
            return real(self, *a, **k)

        monkeypatch.setattr(Servo, "update", stop_at_5)
        out = tmp_path / exc.__name__
        if code is not None:
            assert cli.main(argv + ["--out", str(out)]) == code
            assert json.loads((out / "commands.json").read_text())["interrupted"] is True
            assert ServoLog.load(out / "servo_log.npz").t.shape == (4,) and not (out / "servo_log.jsonl").exists()
            assert ServoLog.load(out / "servo_log.npz").status.tolist()[:1] == [json.loads((out / "commands.json").read_text())["commands"][0]["status"]]
        else:
            with pytest.raises(RuntimeError):
                cli.main(argv + ["--out", str(out)])
            assert ServoLog.load(out / "servo_log.jsonl").t.shape == (4,)  # the stream up to the crash
        assert len((out / "commands.csv").read_text().splitlines()) == 1 + 4
    monkeypatch.setattr(Servo, "update", real)
    capsys.readouterr()
    assert cli.main(argv + ["--out", str(tmp_path / "KeyboardInterrupt")]) == 2
    err = capsys.readouterr().err.strip()
    assert "already holds a servo run" in err and "--force" in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_servo_status_timeout_and_irregular_frames(rendered_run):
    """The stop rule, the time-out, measured frame intervals and bad input,
    on the rendered run's detections."""
    root, gains, camera, sim_out = rendered_run
    trace = np.load(sim_out / "trace.npz")
    pix, vis, q = trace["detected_pixels"], trace["detected_visible"], trace["q"]
    # The commanded reading of the camera's motion: with the joints recorded at the nominal times, the
    # measured motion over a late interval is the same joint change, and the interval would hardly matter.
    servo = Servo(str(gains), camera=str(camera), camera_motion="commanded")
    dt = float(servo.config.dt)
    blind = np.full((4, 2), np.nan)
    assert servo.update(blind, q[0], 0.0).status == "target lost"  # never seen: no motion
    first = servo.update((pix[0], vis[0]), q[0], dt)
    assert first.status == "tracking" and np.any(first.u != 0) and first.valid_until == pytest.approx(dt + servo.timeout)
    np.testing.assert_allclose(first.twist[:3], -first.u[:3] - np.cross([0.0, -first.u[4], -first.u[3]], first.pose[:3]), atol=1e-6)
    assert servo.command_at(first.valid_until - 1e-3) is first
    assert servo.command_at(first.valid_until + 1e-3).status == "stopped"  # the command time-out
    # Measured intervals: frames 20 % late change the Kalman prediction (the
    # interval is data: another program); an interval a hair off the nominal
    # one takes that program too and gives the nominal commands (continuity).
    late = [servo.update((pix[k], vis[k]), q[k], dt + k * 1.2 * dt).u for k in range(1, 6)]
    ref = [Servo(str(gains), camera=str(camera), camera_motion="commanded") for _ in range(2)]
    nominal = [ref[0].update((pix[k], vis[k]), q[k], k * dt).u for k in range(6)][1:]
    hair = [ref[1].update((pix[k], vis[k]), q[k], k * dt * (1 + 1e-5)).u for k in range(6)][1:]
    late_change = np.max(np.abs(np.array(late) - np.array(nominal)))  # measured 0.09 m/s
    hair_change = np.max(np.abs(np.array(hair) - np.array(nominal)))  # 2e-3: the sat law's high gain inside its band
    assert late_change > 0.01 and 0 < hair_change < 0.05 * late_change
    lost = [servo.update(blind, q[6], dt + 6 * 1.2 * dt + i * dt) for i in range(1, servo.config.stop_after_lost + 3)]
    assert lost[0].status == "coasting" and lost[-1].status == "target lost" and np.all(lost[-1].joint_velocities == 0)
    t = lost[-1].timestamp + 10 * servo.timeout  # a stall: the robot stopped on the time-out
    stalled = servo.update((pix[7], vis[7]), q[7], t)
    assert stalled.status == "stopped" and np.all(stalled.u == 0)
    assert servo.update((pix[8], vis[8]), q[8], t + dt).status == "tracking"  # restarted on the stalled frame
    with pytest.raises(ValueError, match="timestamp must increase"):
        servo.update((pix[9], vis[9]), q[9], t)
    with pytest.raises(ValueError, match="joint_positions"):
        servo.update((pix[9], vis[9]), q[9][:5], t + 2 * dt)
    with pytest.raises(ValueError, match="frame_or_features: the frame is 640x480"):
        servo.update(np.zeros((480, 640, 3), np.uint8), q[9], t + 2 * dt)
    with pytest.raises(ValueError, match="controller='pbvs'"):
        Servo(str(gains), controller="pbvs")
    with pytest.raises(ValueError, match="camera"):
        Servo(str(gains), camera=str(root / "missing.json"))
    # The file's limits name the robot they were computed for (limits.source.robot_name).
    from jaxvs.robot import UR5E

    with pytest.raises(ValueError, match="was tuned for the robot 'rv2aj_gantry'"):
        Servo(str(gains), camera=str(camera), robot=UR5E)


@pytest.mark.slow
def test_replay_warns_when_the_image_does_not_follow_the_commands(rendered_run, tmp_path, capsys):
    """The rendered run replayed with its own joints is a real loop (the
    measured relative motion is the commanded one); its first frame held for
    the whole video, with an ideal robot that moves, is a recording played
    open loop: one warning, on stderr and in commands.json."""
    from jaxvs.vision import VideoWriter

    root, gains, camera, sim_out = rendered_run
    closed = tmp_path / "closed"
    argv = ["servo", "--video", str(sim_out / "camera_raw.mkv"), "--params", str(gains), "--camera", str(camera),
            "--joints", str(sim_out / "trace.npz"), "--out", str(closed), "--quiet"]
    assert cli.main(argv) == 0
    data = json.loads((closed / "commands.json").read_text())
    assert data["warnings"] == [] and 0.7 < data["response"] < 1.3, data["response"]
    assert "does not follow" not in capsys.readouterr().err
    cap = cv2.VideoCapture(str(sim_out / "camera_raw.mkv"))
    ok, first = cap.read()
    cap.release()
    still = tmp_path / "still.mkv"
    with VideoWriter(still, 30.0, (first.shape[1], first.shape[0])) as w:
        for _ in range(30):
            w.write(first[:, :, ::-1])
    stamps = tmp_path / "t.csv"
    stamps.write_text("# seconds\n" + "".join(f"{k / 30:.6f}\n" for k in range(30)))
    opened = tmp_path / "open"
    argv = ["servo", "--video", str(still), "--params", str(gains), "--camera", str(camera), "--timestamps", str(stamps),
            "--out", str(opened), "--quiet"]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert err.count("does not follow the commands") == 1, err
    data = json.loads((opened / "commands.json").read_text())
    assert data["response"] < 0.3 and len(data["warnings"]) == 1
    # A live source runs the same loop (a file given as the device: frames timed by the clock).
    live = tmp_path / "live"
    argv = ["servo", "--capture", str(still), "--params", str(gains), "--camera", str(camera), "--max-frames", "5",
            "--out", str(live), "--quiet"]
    assert cli.main(argv) == 0
    data = json.loads((live / "commands.json").read_text())
    times = [c["timestamp"] for c in data["commands"]]
    assert data["frames"] == 5 and all(b > a for a, b in zip(times, times[1:]))
    # Bad timestamps and sources: one line, exit 2.
    for text, match in (("0\n0.1\n0.05\n", "must increase"), ("0\nnan\n", "finite"), ("0\n0.1\n", "2 times")):
        stamps.write_text(text)
        argv = ["servo", "--video", str(still), "--params", str(gains), "--camera", str(camera), "--timestamps", str(stamps),
                "--out", str(tmp_path / "bad"), "--quiet"]
        assert cli.main(argv) == 2
        assert match in capsys.readouterr().err
    assert cli.main(["servo", "--capture", "/dev/no-such-camera", "--params", str(gains), "--out", str(tmp_path / "b2")]) == 2
    assert "--capture: cannot open" in capsys.readouterr().err


@pytest.fixture(scope="module")
def exp1_marker_runs(rendered_run, tmp_path_factory):
    """4 s of Exp. I rendered with the ArUco marker and with the AprilTag
    (`--target aruco | apriltag`: the same 8 cm square, the same camera
    file, gains and seed), each video replayed by `jaxvs servo` from its
    sidecar."""
    root, gains, camera, _ = rendered_run
    runs = {}
    for target in ("aruco", "apriltag"):
        sim_out = tmp_path_factory.mktemp(target) / "sim"
        assert cli.main(["simulate", "--render", "--target", target, "--duration", "4", "--camera", str(camera),
                         "--params", str(gains), "--arm", "runtime", "--quiet", "--out", str(sim_out)]) == 0
        replay = sim_out.parent / "servo"
        assert cli.main(["servo", "--video", str(sim_out / "camera_raw.mkv"), "--params", str(gains), "--out", str(replay),
                         "--quiet"]) == 0
        runs[target] = (np.load(sim_out / "trace.npz"), json.loads((replay / "commands.json").read_text()))
    return runs


@pytest.mark.slow
def test_an_apriltag_video_servos_like_the_aruco_one(exp1_marker_runs):
    """The same counts of each status within 3 frames, and both loops end
    inside the success band (MetricsConfig.settle_tolerance)."""
    from collections import Counter

    from jaxvs.sim import MetricsConfig

    counts = {target: Counter(c["status"] for c in data["commands"]) for target, (_, data) in exp1_marker_runs.items()}
    assert sum(counts["apriltag"].values()) == sum(counts["aruco"].values()) == 120
    for status in set(counts["aruco"]) | set(counts["apriltag"]):
        assert abs(counts["aruco"][status] - counts["apriltag"][status]) <= 3, counts
    band = np.asarray(MetricsConfig().settle_tolerance) * np.array([1e-2, 1e-2, 1e-2, np.pi / 180, np.pi / 180])  # SI
    for target, (trace, data) in exp1_marker_runs.items():
        final = np.asarray(trace["e_true"])[-1]
        assert np.all(np.abs(final) <= band), (target, final, band)
        assert data["target"] == target  # from the sidecar

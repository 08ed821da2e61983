"""Identification from a servo log (jaxvs.identify), the log itself
(jaxvs.servo_log), the simulator's logs (jaxvs.sim.record_log) and tuning
on an identified model (TuneConfig.model, jaxvs tune --model)."""

import dataclasses
import json
import math

import jax
import numpy as np
import pytest

import jaxvs.sim as sim
from jaxvs import camera_file, cli
from jaxvs.control import paper_gains
from jaxvs.identify import IdentificationError, IdentifiedModel, Parameter, identify
from jaxvs.servo_log import ServoLog
from jaxvs.sim.mismatch import TRAIN_MISMATCH, Mismatch

#: The test's cell: focal -1.5 %, hand-eye (-1.5, 2, 1) mm and (-0.6, 0.7, -1.2) deg, two frames of latency beyond the
#: arm's own one, a servo 1.4x slower than the model's 50 ms.
FOCAL = -0.015
MOUNT = np.array([-0.0015, 0.002, 0.001, math.radians(-0.6), math.radians(0.7), math.radians(-1.2)])
EXTRA_LATENCY, LAG = 2, 1.4


@pytest.fixture(scope="module")
def cell_log():
    """20 s of Exp. II's moves (scenarios.identification) tracked with Table 1's
    gains on the paper's arm, through the test's cell, at the "ideal"
    sensing's 0.12 px (the rendered discs' measured noise)."""
    config = sim.default_sim_config(sensing="ideal", max_fault_latency=EXTRA_LATENCY)
    faults = sim.Faults(focal_error=np.float32(FOCAL), mount_error=MOUNT.astype(np.float32), latency=np.int32(EXTRA_LATENCY),
                        servo_lag_scale=np.float32(LAG))
    log = sim.record_log(paper_gains(), config, sim.scenarios.identification(), jax.random.key(3), faults=faults)
    return log, config


@pytest.fixture(scope="module")
def cell_model(cell_log):
    return identify(cell_log[0])


def test_a_simulated_log_has_the_runtime_fields(cell_log):
    log, config = cell_log
    assert log.n_frames == 600 and log.pixels.shape == (600, 4, 2) and log.joints.shape == log.commands.shape == (600, 6)
    np.testing.assert_allclose(np.diff(log.t), config.dt, rtol=1e-9)
    assert set(np.unique(log.status)) <= {"tracking", "target lost", "stopped", "rejected"}
    assert log.visible.all(1).mean() > 0.95 and np.isnan(log.pixels[~log.visible]).all()
    # The arm runs the joint velocities sent 3 frames earlier through its lag: the joints' increments lag the commands.
    w = np.diff(log.joints, axis=0) / config.dt
    a = -math.expm1(-config.dt / (config.servo_time_constant * LAG))
    pred = w[2:-1] + a * (log.commands[:-4][:w.shape[0] - 3] - w[2:-1])
    moving = np.abs(w[3:]).max(1) > 0.05
    err = np.abs(w[3:] - pred)[moving]
    assert np.median(err) < 1e-3 * np.median(np.abs(w[3:][moving]))


def test_identification_recovers_the_cell(cell_model):
    """The issue's bars: focal within 0.4 %, hand-eye within 0.7 mm and
    0.15 deg per axis, the latency exactly, the servo's time constant
    within 20 %, the pixel noise within 10 %; every parameter identifiable."""
    m = cell_model
    assert m.unidentifiable() == []
    assert abs(m["focal_error"].value - FOCAL) < 0.004
    assert np.max(np.abs(m.mount_error[:3] - MOUNT[:3])) < 0.7e-3
    assert np.max(np.abs(np.degrees(m.mount_error[3:] - MOUNT[3:]))) < 0.15
    assert m["latency"].value == 1 + EXTRA_LATENCY
    assert abs(m["servo_time_constant"].value / (0.05 * LAG) - 1) < 0.2
    assert abs(m["pixel_sigma"].value / 0.12 - 1) < 0.1
    for p in m.parameters.values():  # intervals around the values, and narrower than the bars
        assert p.low <= p.value <= p.high
    assert m["focal_error"].half_width < 0.004 and max(m[k].half_width for k in ("mount_x", "mount_y", "mount_z")) < 0.7e-3
    assert m.segments == 7 and m.frames > 300 and m.residual_rms < 0.15
    table = m.table()
    assert "focal_error [%]" in table and "not identifiable" not in table


CAMERA_FIT = ("focal_error", "mount_x", "mount_y", "mount_z", "mount_roll", "mount_pitch", "mount_yaw", "pixel_sigma")


@pytest.mark.slow
def test_a_creeping_target_or_outliers_leave_the_camera_unidentified_not_wrong(cell_log, cell_model):
    """Outside the fit's assumptions (a target resting between moves, white
    Gaussian pixel noise) its intervals are too narrow: a target creeping at
    1 mm/s (far below the 3 cm/s 'at rest' threshold) gave a hand-eye error
    of -6.1 mm on y against the truth's 2 mm, marked identifiable (a 0.2 deg/s
    turn is caught the same way: lag-1 autocorrelation +0.07, z = 4.1); 2 % of the
    pixels off by 15 px gave sigma = 1.9 px against 0.12. The residual checks
    (lag-1 autocorrelation, one-sided at 1 %; RMS against the median absolute
    residual) now leave every camera parameter unidentified, with the reason,
    and the arm's latency and lag, fitted from the joints, stay identified."""
    log, config = cell_log
    truth = {"focal_error": FOCAL, **dict(zip(CAMERA_FIT[1:7], MOUNT)), "pixel_sigma": 0.12,
             "latency": 1 + EXTRA_LATENCY, "servo_time_constant": 0.05 * LAG}
    faults = sim.Faults(focal_error=np.float32(FOCAL), mount_error=MOUNT.astype(np.float32), latency=np.int32(EXTRA_LATENCY),
                        servo_lag_scale=np.float32(LAG))
    traj = sim.scenarios.identification()
    wp = np.array(traj.world_poses)
    wp[:, 0] += 0.001 * np.arange(wp.shape[0]) * config.dt  # 1 mm/s along the world's x, the whole log
    creep = sim.record_log(paper_gains(), config, dataclasses.replace(traj, world_poses=wp), jax.random.key(3), faults=faults)
    wp = np.array(traj.world_poses)
    wp[:, 5] += math.radians(0.2) * np.arange(wp.shape[0]) * config.dt  # a 0.2 deg/s turn about the world's z
    turn = sim.record_log(paper_gains(), config, dataclasses.replace(traj, world_poses=wp), jax.random.key(3), faults=faults)
    px, rng = np.array(log.pixels), np.random.default_rng(0)
    seen = np.argwhere(log.visible)
    hit = seen[rng.choice(len(seen), len(seen) // 50, replace=False)]
    px[hit[:, 0], hit[:, 1]] += rng.normal(0.0, 15.0, (len(hit), 2))
    outliers = dataclasses.replace(log, pixels=px)
    for name, bad, why in (("creep", creep, "not white"), ("turn", turn, "not white"), ("outliers", outliers, "not Gaussian")):
        m = identify(bad)
        assert sorted(m.unidentifiable()) == sorted(CAMERA_FIT), (name, m.unidentifiable())
        assert all(why in m[k].reason for k in CAMERA_FIT), (name, m["focal_error"].reason)
        for k, p in m.parameters.items():  # nothing identifiable is more than 3.5 sigma from the truth
            if p.identifiable and p.high > p.low:
                assert abs(p.value - truth[k]) <= 3.5 * (p.high - p.low) / 2 / 1.96, (name, k, p)
        assert m["latency"].value == 1 + EXTRA_LATENCY and m["servo_time_constant"].identifiable
    # The clean log passes both checks: its fit (the module's model) identifies every parameter.
    assert cell_model.unidentifiable() == []


def test_the_model_is_the_cell_in_the_simulator_and_in_tuning(cell_model, cell_log, tmp_path):
    m, config = cell_model, cell_log[1]
    f = m.to_faults(config)
    assert int(f.latency) == EXTRA_LATENCY and abs(float(f.servo_lag_scale) - LAG) < 0.2 * LAG
    np.testing.assert_allclose(np.asarray(f.mount_error), m.mount_error, rtol=1e-6)
    mm = m.to_mismatch(TRAIN_MISMATCH, config)
    assert mm.latency == (EXTRA_LATENCY, EXTRA_LATENCY) and mm.target_speed == TRAIN_MISMATCH.target_speed
    assert mm.focal_centre == pytest.approx(m["focal_error"].value)
    faults, _ = mm.sample(jax.random.key(0), 256)  # draws centred on the model, within its intervals
    assert np.all(np.abs(np.asarray(faults.focal_error) - mm.focal_centre) <= mm.focal_error + 1e-7)
    trans = np.asarray(faults.mount_error)[:, :3]
    assert np.all(np.abs(trans - np.asarray(mm.mount_centre[:3])) <= mm.mount_translation + 1e-7)
    assert abs(trans.mean(0) - m.mount_error[:3]).max() < 0.2 * mm.mount_translation + 1e-6
    # A model the simulator cannot be is refused, not clamped: another robot, a latency out of range or not a
    # whole number of frames, a noise of 0 or beyond the mismatch's range.
    def changed(name, **fields):
        return dataclasses.replace(m, parameters={**m.parameters, name: dataclasses.replace(m[name], **fields)})

    for bad, match in ((dataclasses.replace(m, robot="ur5e"), "identified on the robot 'ur5e'"),
                       (changed("latency", value=25.0, low=25.0, high=25.0), "latency: 25 frames"),
                       (changed("latency", value=-3.0, low=-3.0, high=-3.0), "latency: -3 frames"),
                       (changed("latency", value=2.5, low=2.5, high=2.5), "latency: 2.5 frames"),
                       (changed("pixel_sigma", low=0.0), "pixel_sigma"),
                       (changed("pixel_sigma", high=1e4), "pixel_sigma"),
                       (changed("servo_time_constant", high=10.0), "servo_time_constant")):
        with pytest.raises(ValueError, match=match):
            bad.to_mismatch(TRAIN_MISMATCH, config)
    # A mismatch without centres keeps the dict (and so the tuning hashes) it had before centres existed.
    assert "focal_centre" not in Mismatch().as_dict() and "mount_centre" not in TRAIN_MISMATCH.as_dict()
    assert Mismatch.from_dict(mm.as_dict()) == mm
    # The file: round trip, and TuneConfig.model centres the training and held-out mismatch on it.
    path = m.save(tmp_path / "model.json")
    assert IdentifiedModel.load(path).as_dict() == m.as_dict()
    from tuning import TuneConfig, config_hash

    tc = TuneConfig(model=str(path), sensing="ideal")
    assert tc.mismatch.focal_centre == pytest.approx(m["focal_error"].value) and tc.mismatch.latency == (EXTRA_LATENCY,) * 2
    assert tc.test_mismatch.target_speed == TuneConfig().test_mismatch.target_speed
    assert dataclasses.replace(tc, seed=1).mismatch == tc.mismatch  # re-centring is idempotent
    assert config_hash(tc) != config_hash(TuneConfig(sensing="ideal"))
    with pytest.raises(ValueError, match="TuneConfig.model"):
        TuneConfig(model=str(tmp_path / "missing.json"))


def test_bad_model_files_are_refused(cell_model, tmp_path):
    good = cell_model.as_dict()
    cases = [({**good, "schema": "jaxvs.gains"}, "schema"),
             ({**good, "schema_version": 9}, "schema_version"),
             ({**good, "parameters": {k: v for k, v in good["parameters"].items() if k != "latency"}}, "missing"),
             ({**good, "parameters": {**good["parameters"], "focal_error": {**good["parameters"]["focal_error"], "value": 0.5}}},
              "outside its interval"),
             ({**good, "parameters": {**good["parameters"], "latency": {**good["parameters"]["latency"], "identifiable": "yes"}}},
              "identifiable must be")]
    for i, (data, match) in enumerate(cases):
        path = tmp_path / f"bad{i}.json"
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=match):
            IdentifiedModel.load(path)
    with pytest.raises(ValueError, match="identifiable but without a value"):
        IdentifiedModel(parameters={**cell_model.parameters, "latency": Parameter(None, None, None, True)})


def test_servo_log_file_round_trip_and_bad_files(cell_log, tmp_path):
    log = cell_log[0]
    path = log.save(tmp_path / "log.npz")
    back = ServoLog.load(path)
    for name in ("t", "visible", "joints", "commands", "points_obj", "status"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))
    np.testing.assert_array_equal(np.isnan(back.pixels), np.isnan(log.pixels))
    assert back.camera == log.camera and back.robot == log.robot and back.dt == log.dt
    assert [p.name for p in tmp_path.iterdir()] == ["log.npz"]  # atomic: no temp file left
    arrays = dict(np.load(path))
    bad = {"missing": ({k: v for k, v in arrays.items() if k != "commands"}, r"missing columns \['commands'\]"),
           "version": ({**arrays, "header": np.array(json.dumps({**json.loads(str(arrays["header"])), "schema_version": 7}))},
                       "schema_version"),
           "nan_joints": ({**arrays, "joints": np.where(np.arange(600)[:, None] == 5, np.nan, arrays["joints"])}, "joints must be finite"),
           "short": ({k: (v[:1] if k in ("t", "pixels", "visible", "joints", "commands", "status") else v) for k, v in arrays.items()},
                     "too few frames")}
    for name, (data, match) in bad.items():
        np.savez(tmp_path / f"{name}.npz", **data)
        with pytest.raises(ValueError, match=match):
            ServoLog.load(tmp_path / f"{name}.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a servo log"):
        ServoLog.load(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError):
        ServoLog.load(tmp_path / "none.npz")


def test_bad_logs_are_one_line_errors(cell_log):
    log = cell_log[0]
    cut = lambda k: dataclasses.replace(log, t=log.t[:k], pixels=log.pixels[:k], visible=log.visible[:k],  # noqa: E731
                                        joints=log.joints[:k], commands=log.commands[:k], status=log.status[:k])
    with pytest.raises(IdentificationError, match="too few frames"):
        identify(cut(20))
    blind = dataclasses.replace(log, visible=np.zeros_like(log.visible))
    with pytest.raises(IdentificationError, match="never seen whole"):
        identify(blind)
    # Logs no camera and robot could have recorded: refused in one line, before any fit.
    impossible = [(dataclasses.replace(log, camera={**log.camera, "fx": 0.004, "fy": 0.004}), {}, "not a real camera"),
                  (dataclasses.replace(log, pixels=log.pixels * 1e12), {}, "outside the"),
                  (dataclasses.replace(log, joints=log.joints + np.array([0, 0, 0, 0, 0, 10.0])), {}, r"\['J5'\] leave"),
                  (dataclasses.replace(log, t=log.t * 1000.0), {}, "frames come every"),
                  (log, {"target": np.array([1e9, 0, 0, 0, 0, 0])}, "out of any robot's reach")]
    for bad, kwargs, match in impossible:
        with pytest.raises(IdentificationError, match=match) as info:
            identify(bad, **kwargs)
        assert "\n" not in str(info.value)
    # The arm at rest, the target still: nothing but the noise is identifiable, and the error says why for each.
    n = 90
    still = dataclasses.replace(cut(n), joints=np.repeat(log.joints[:1], n, 0), commands=np.zeros((n, 6)),
                                pixels=log.pixels[:1] + np.random.default_rng(0).normal(0, 0.12, (n, 4, 2)),
                                visible=np.ones((n, 4), bool))
    with pytest.raises(IdentificationError, match="no motion to excite") as info:
        identify(still)
    text = str(info.value)
    assert "\n" not in text and all(k in text for k in ("focal_error", "mount_x", "latency", "servo_time_constant"))
    assert "commands hardly vary" in text and "camera turned 0.0, 0.0, 0.0 deg" in text
    with pytest.raises(IdentificationError, match="robot"):
        identify(dataclasses.replace(log, robot="my_arm"))


def test_jaxvs_identify_and_tune_model_on_the_command_line(cell_log, tmp_path, capsys):
    log_path = cell_log[0].save(tmp_path / "servo_log.npz")
    out = tmp_path / "model.json"
    assert cli.main(["identify", str(log_path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "95 % interval" in printed and "mount_yaw [deg]" in printed and out.is_file()
    assert IdentifiedModel.load(out).source == str(log_path)
    assert cli.main(["identify", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m2.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "LOG" in err and not (tmp_path / "m2.json").exists()
    assert cli.main(["identify", str(log_path), "--target", "1,2", "--out", str(tmp_path / "m3.json")]) == 2
    assert "--target" in capsys.readouterr().err
    # A camera other than the log's own is refused (against one 10 % off the fit found a focal error of
    # 9.7 +- 0.4 %, z up to 40, with no warning); the log's own header camera is taken.
    log = cell_log[0]
    other = dataclasses.replace(log.model_camera(), fx=log.model_camera().fx * 1.1)
    camera_file.save_camera(tmp_path / "other.json", other)
    assert cli.main(["identify", str(log_path), "--camera", str(tmp_path / "other.json"), "--out", str(tmp_path / "m4.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not the camera the log's pixels were measured with" in err and "fx" in err
    assert "--camera-override" in err and not (tmp_path / "m4.json").exists()
    with pytest.raises(IdentificationError, match="camera: not the camera"):
        identify(log, camera=other)
    assert cli.main(["tune", "--check", "--model", str(out), "--out", str(tmp_path / "tune")]) == 0
    config = json.loads(capsys.readouterr().out.split("\n", 2)[2])
    assert config["model"] == str(out) and config["mismatch"]["latency"] == [EXTRA_LATENCY, EXTRA_LATENCY]
    assert cli.main(["tune", "--check", "--model", str(tmp_path / "none.json"), "--out", str(tmp_path / "tune")]) == 2
    assert "--model" in capsys.readouterr().err

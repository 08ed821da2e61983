"""Reliability at the edges: checkpoints that cannot mix runs, divergence,
output-folder locks, files that cannot be trusted; the flag and file checks
at the CLI boundary are in tests/test_input_checks.py."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from cli_checks import TINY, one_line_error as _one_line_error, tiny_config as _config
from jaxvs import camera_file, cli, io
from jaxvs import control as C
from jaxvs.files import LOCK_NAME, OutputLock
from jaxvs.cli.tune import run_tune
from tuning import TuneConfig, tune


# ---------------------------------------------------------------- tuning runs


def _identified_model(path):
    """An identified model as jaxvs identify writes it: focal +0.5 %, a
    1 mm / 0.3 deg hand-eye error, 2 frames of latency in all (one beyond
    the paper arm's: the queue the default mismatch sizes), a 60 ms servo."""
    import math

    from jaxvs.identify import IdentifiedModel, Parameter

    def p(v, h):
        return Parameter(v, v - h, v + h, True)

    rot = math.radians(0.3)
    params = {"focal_error": p(0.005, 0.002), "mount_x": p(0.001, 3e-4), "mount_y": p(-0.001, 3e-4), "mount_z": p(0.0, 5e-4),
              "mount_roll": p(rot, 1e-3), "mount_pitch": p(-rot, 1e-3), "mount_yaw": p(0.0, 1e-3), "latency": p(2.0, 0.0),
              "servo_time_constant": p(0.06, 0.005), "pixel_sigma": p(1.3, 0.05)}
    return IdentifiedModel(parameters=params, robot="rv2aj_gantry", frames=500, segments=6, residual_rms=1.3).save(path)


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """One tiny finished tuning run (6 steps) on an identified model
    (``--config`` with ``model``), shared by the checkpoint tests and the
    kill-and-resume test."""
    out = tmp_path_factory.mktemp("tuned") / "run"
    cfg_path = tmp_path_factory.mktemp("cfg") / "cfg.json"
    model = _identified_model(cfg_path.parent / "model.json")
    cfg_path.write_text(json.dumps({**TINY, "model": str(model)}))
    assert cli.main(["tune", "--config", str(cfg_path), "--out", str(out), "--quiet"]) == 0
    return out, cfg_path


@pytest.mark.slow
def test_the_tuned_file_records_the_model_it_was_tuned_for(tuned):
    out, cfg = tuned
    model_path = json.loads(cfg.read_text())["model"]
    metrics = io.read_gains_file(out / "tuned_gains.json")["metrics"]
    assert metrics["model"]["file"] == model_path
    assert metrics["model"]["parameters"]["focal_error"]["value"] == 0.005
    # Trained and held out on mismatch centred on it, with the intervals' half-widths as widths.
    for name in ("training_mismatch", "distribution"):
        mm = metrics[name] if name == "training_mismatch" else metrics["mismatch"][name]
        assert mm["focal_centre"] == 0.005 and mm["focal_error"] == pytest.approx(0.002)
        assert mm["latency"] == [1, 1] and mm["servo_lag"] == pytest.approx([1.1, 1.3])
        assert mm["mount_centre"][:3] == [0.001, -0.001, 0.0] and mm["mount_translation"] == pytest.approx(5e-4)


@pytest.mark.slow
def test_resume_refuses_another_runs_checkpoint(tuned, capsys, tmp_path):
    out, cfg = tuned
    before = (out / "tuned_gains.json").read_bytes()
    err = _one_line_error(capsys, cli.main(["tune", "--controller", "pbvs", "--config", str(cfg), "--out", str(out), "--resume"]))
    assert "another run" in err and "controller" in err
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**TINY, "seed": 7, "learning_rate": 0.3}))
    err = _one_line_error(capsys, cli.main(["tune", "--config", str(other), "--out", str(out), "--resume"]))
    assert "seed: checkpoint 0, this run 7" in err and "learning_rate" in err
    # A plain rerun does not overwrite the finished run's gains.
    err = _one_line_error(capsys, cli.main(["tune", "--config", str(cfg), "--out", str(out)]))
    assert "--force" in err
    assert (out / "tuned_gains.json").read_bytes() == before


@pytest.mark.slow
def test_resuming_a_finished_run_changes_nothing(tuned):
    out, cfg = tuned
    from tuning import load_tune_config

    config = load_tune_config(cfg)
    first = json.loads((out / "tune_summary.json").read_text())
    # The keys docs/tuning.md documents, no more and no fewer.
    assert set(first) == {"config", "config_hash", "steps_run", "stopped_early", "diverged", "validation_improved",
                          "warnings", "seconds", "metrics", "gains_file"}
    again = tune(config, checkpoint=out / "checkpoint.npz", resume=True, progress=False)
    assert again.steps_run == first["steps_run"] == TINY["steps"]
    g = io.load_gains(out / "tuned_gains.json")
    np.testing.assert_allclose(np.asarray(again.gains.lambda_), np.asarray(g.lambda_), rtol=1e-12)


_KILLED_AT_STEP_3 = """
import os, signal, sys
import tuning
from jaxvs import cli

tune = tuning.tune


def kill_at_step_3(info):  # a tune() callback runs before its step's checkpoint: step 2's is the last
    if info.step == 3:
        os.kill(os.getpid(), signal.SIGKILL)


def killed_tune(*args, callbacks=(), **kwargs):
    return tune(*args, callbacks=[*callbacks, kill_at_step_3], **kwargs)


tuning.tune = killed_tune
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_kill_and_resume_gives_the_same_gains(tuned, tmp_path):
    """Kill ``jaxvs tune`` (SIGKILL, from inside its third step, so the
    point is the same on every machine) after two checkpoints, resume it,
    and compare with the uninterrupted run of the same config and seed.
    Both subprocesses read this process's compilation cache (conftest), which
    the ``tuned`` run filled with the same programs; an entry a killed write
    left partial would only be recompiled (JAX warns on unreadable entries)."""
    import signal

    straight, cfg = tuned
    killed = tmp_path / "killed"
    args = ["tune", "--config", str(cfg), "--out", str(killed), "--quiet"]
    script = tmp_path / "killed_tune.py"
    script.write_text(_KILLED_AT_STEP_3)
    proc = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=900)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    step = int(np.load(killed / "checkpoint.npz")["step"])
    assert step == 2 < TINY["steps"], step  # killed mid-run, with a complete checkpoint
    assert not (killed / "tuned_gains.json").exists()
    assert not list(killed.glob("*.tmp*"))  # atomic writes leave no partial files
    assert (killed / LOCK_NAME).exists()  # the killed process's lock, stale now
    resumed = subprocess.run([sys.executable, "-m", "jaxvs", *args, "--resume"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    a = io.load_gains(killed / "tuned_gains.json")
    b = io.load_gains(straight / "tuned_gains.json")
    for k in ("lambda_", "beta0", "eps"):
        np.testing.assert_allclose(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)), rtol=1e-12)
    assert json.loads((killed / "tune_summary.json").read_text())["steps_run"] == TINY["steps"]


@pytest.mark.slow
@pytest.mark.parametrize("damage, match", [
    (lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "unreadable"),
    (lambda p: np.savez(p, step=np.asarray(1)), "no config record"),
    (lambda p: p.write_bytes(b"\x80\x04\x95" + b"pickle" * 10), "unreadable"),
])
def test_damaged_checkpoints_are_refused(tuned, tmp_path, capsys, damage, match):
    out, cfg = tuned
    copy = tmp_path / "run"
    copy.mkdir()
    ck = copy / "checkpoint.npz"
    ck.write_bytes((out / "checkpoint.npz").read_bytes())
    damage(ck)
    err = _one_line_error(capsys, cli.main(["tune", "--config", str(cfg), "--out", str(copy), "--resume"]))
    assert match in err


@pytest.mark.slow
def test_divergence_keeps_the_best_gains_and_exits_3(tmp_path, capsys):
    # A 1e6 step on the ideal arm makes the objective non-finite at once (on
    # the paper's arm its servo lag keeps this 6-frame run finite).
    cfg = _config(tmp_path, learning_rate=1e6, clip_norm=1e6, arm="ideal")
    out = tmp_path / "run"
    code = cli.main(["tune", "--config", cfg, "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert code == cli.EXIT_DIVERGED, captured.err
    assert "non-finite" in captured.err
    g = io.load_gains(out / "tuned_gains.json")  # the best validated gains: the start, here
    np.testing.assert_allclose(np.asarray(g.lambda_), np.asarray(C.paper_gains().lambda_), rtol=1e-9)
    summary = json.loads((out / "tune_summary.json").read_text())
    assert summary["diverged"] is True and summary["steps_run"] == 0
    ck = np.load(out / "checkpoint.npz")
    assert all(np.all(np.isfinite(ck[k])) for k in ck.files if k.startswith("leaf") and ck[k].dtype.kind == "f")
    # Resumed, the diverged run stays diverged: its record and the file's note survive.
    code = cli.main(["tune", "--config", cfg, "--out", str(out), "--quiet", "--resume"])
    assert code == cli.EXIT_DIVERGED, capsys.readouterr().err
    assert json.loads((out / "tune_summary.json").read_text())["diverged"] is True
    assert "diverged" in io.read_gains_file(out / "tuned_gains.json")["notes"]


@pytest.mark.slow
def test_resume_without_a_checkpoint_does_not_overwrite_a_finished_run(tuned, tmp_path, capsys):
    out, cfg = tuned
    copy = tmp_path / "run"
    copy.mkdir()
    (copy / "tuned_gains.json").write_bytes((out / "tuned_gains.json").read_bytes())
    err = _one_line_error(capsys, cli.main(["tune", "--config", str(cfg), "--out", str(copy), "--resume"]))
    assert "no checkpoint.npz" in err and "--force" in err
    assert (copy / "tuned_gains.json").read_bytes() == (out / "tuned_gains.json").read_bytes()


def test_a_checkpoint_knows_its_camera_files_contents(tmp_path):
    """The identity a resume must match holds the camera's parameters: the
    same path with other contents is another run."""
    from jaxvs import camera as cam
    from tuning import checkpoint_differences as _differences, checkpoint_identity as _checkpoint_identity

    path = camera_file.save_camera(tmp_path / "cam.json", cam.paper_camera())
    config = TuneConfig(**TINY, camera=str(path))
    before = _checkpoint_identity(config, (np.zeros(3),))
    camera_file.save_camera(path, cam.paper_camera(pixel_pitch=cam.PAPER_PIXEL_PITCH * 1.01))
    diff = _differences(before, _checkpoint_identity(config, (np.zeros(3),)))
    assert diff and diff[0].startswith("camera:")
    assert not _differences(before, before)


def test_beta_max_is_bounded_by_what_a_gains_file_holds(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["tune", "--beta-max", "1e300,1,1,1,1", "--check", "--out", str(tmp_path / "t")])
    assert exc.value.code == 2 and "up to 1e+06" in capsys.readouterr().err
    with pytest.raises(ValueError, match="at most 1e\\+06"):
        TuneConfig(beta_max=(1e7, 1.0, 1.0, 1.0, 1.0))


def test_no_output_replaces_an_input(tmp_path, capsys):
    gains = io.save_gains(tmp_path / "g.json", C.paper_gains())
    before = gains.read_bytes()
    err = _one_line_error(capsys, cli.main(["evaluate", "--params", str(gains), "--out", str(gains)]))
    assert "--out" in err and "--params" in err and gains.read_bytes() == before
    images = tmp_path / "images"
    images.mkdir()
    (images / "v0.png").write_bytes(b"an image")
    err = _one_line_error(capsys, cli.main(["calibrate", "--images", str(images), "--board", "checkerboard:9x6:0.02",
                                            "--out", str(images / "v0.png")]))
    assert "--images" in err and (images / "v0.png").read_bytes() == b"an image"
    out = tmp_path / "sim"
    err = _one_line_error(capsys, cli.main(["simulate", "--render", "--video", str(out / "camera_raw.mkv"), "--out", str(out)]))
    assert "--video" in err and "camera_raw.mkv" in err and not out.exists()


def test_json_files_with_a_key_twice_or_a_fractional_version_are_refused(tmp_path):
    path = io.save_gains(tmp_path / "g.json", C.paper_gains())
    text = path.read_text()
    path.write_text(text.replace('"switch": "sat"', '"switch": "sat", "switch": "sign"'))
    with pytest.raises(ValueError, match="'switch' appears twice"):
        io.load_gains(path)
    path.write_text(text.replace('"schema_version": 2', '"schema_version": 2.0'))
    with pytest.raises(ValueError, match="schema_version 2.0"):
        io.load_gains(path)
    cam_path = camera_file.save_camera(tmp_path / "c.json", __import__("jaxvs").paper_camera())
    cam_path.write_text(cam_path.read_text().replace('"schema_version": 1', '"schema_version": 1.0'))
    with pytest.raises(ValueError, match="schema_version 1.0"):
        camera_file.load_camera(cam_path)


def test_evaluate_refuses_sizes_that_cannot_fit_before_making_them(capsys):
    from jaxvs._cli_checks import check_evaluation_fits

    err = _one_line_error(capsys, cli.main(["evaluate", "--runs", "100000", "--duration", "3600"]))
    assert "--runs" in err and "--duration" in err and "at most --runs" in err
    check_evaluation_fits(64, 300, 30.0, available=2**30)  # 64 x 300 frames: 1.8 MiB
    # half of 8 GiB over 3600 s x 30 frames x 24 B x 4 (generation) per run: 414 runs
    with pytest.raises(ValueError, match="at most --runs 414 at this duration"):
        check_evaluation_fits(10**6, 3600 * 30, 30.0, available=2**33)


# ---------------------------------------------------------------- output folders


def test_a_running_process_holds_the_output_folder(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / LOCK_NAME).write_text(f"{sleeper.pid} jaxvs tune\n")
        err = _one_line_error(capsys, cli.main(["tune", "--config", _config(tmp_path), "--out", str(out), "--check"]))
        assert f"in use by process {sleeper.pid}" in err
    finally:
        sleeper.kill()
        sleeper.wait()
    # Its process gone, the lock is stale: taken over, and the stale temp files of killed writes removed.
    (out / ".tuned_gains.json.jaxvs-abc.tmp").write_bytes(b"partial")
    with OutputLock(out):
        assert not (out / ".tuned_gains.json.jaxvs-abc.tmp").exists()
        assert (out / LOCK_NAME).read_text().split()[0] == str(os.getpid())
    assert not (out / LOCK_NAME).exists()


_RACE = """
import os, sys, time, importlib.util
spec = importlib.util.spec_from_file_location("files", sys.argv[1])
m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)
open(sys.argv[4] + ".ready" + sys.argv[5], "w").close()
while not os.path.exists(sys.argv[4]):  # every process is up and waiting: all go at once
    time.sleep(0.001)
try:
    with m.OutputLock(sys.argv[2], "race"):
        t0 = time.time(); time.sleep(0.15)
        with open(sys.argv[3], "a") as f:
            f.write(f"{t0} {time.time()}\\n")
except ValueError:
    pass
"""


def test_a_stale_lock_is_taken_over_by_one_process_only(tmp_path):
    """Six processes find the same stale lock at once: exactly one holds the
    folder at a time (the check and take-over run under an flock of the
    folder; without it, 12 of 15 such trials had two holders at once). The
    processes start together on a barrier: each says it is ready, and the
    test lets them go once all six are (no clock deadline)."""
    import time

    import jaxvs.files as files_mod

    script = tmp_path / "race.py"
    script.write_text(_RACE)
    for trial in range(5):
        folder, log, go = tmp_path / f"out{trial}", tmp_path / f"log{trial}", tmp_path / f"go{trial}"
        folder.mkdir()
        (folder / LOCK_NAME).write_text("999999999 a killed run\n")
        procs = [subprocess.Popen([sys.executable, str(script), files_mod.__file__, str(folder), str(log), str(go), str(i)])
                 for i in range(6)]
        while len(list(tmp_path.glob(f"go{trial}.ready*"))) < 6:
            assert all(p.poll() is None for p in procs), "a racing process exited before the barrier"
            time.sleep(0.01)
        go.touch()
        for p in procs:
            assert p.wait(timeout=60) == 0
        spans = sorted(tuple(map(float, line.split())) for line in log.read_text().splitlines())
        assert spans and all(b[0] >= a[1] for a, b in zip(spans, spans[1:])), spans
        assert not (folder / LOCK_NAME).exists()


def test_killed_video_writes_are_cleaned_and_outputs_share_one_mode(tmp_path):
    from jaxvs.vision import VideoWriter

    out = tmp_path / "run"
    out.mkdir()
    leftovers = [out / ".annotated.jaxvs-q1w2e3.tmp.mp4", out / ".camera_raw.jaxvs-x9.tmp.mkv",
                 out / ".tuned_gains.json.jaxvs-abc.tmp"]
    for p in leftovers:
        p.write_bytes(b"partial")
    # The user's own files, temp-like names included, are never touched.
    keep = [out / "notes.tmp.txt", out / ".notes.tmp", out / ".thesis.tmp.tex", out / ".draft.json.abc.tmp"]
    for p in keep:
        p.write_text("mine")
    with OutputLock(out):
        assert not any(p.exists() for p in leftovers) and all(p.read_text() == "mine" for p in keep)
    old = os.umask(0o022)
    try:
        with VideoWriter(out / "v.mp4", 30.0, (64, 48)) as w:
            w.write(np.zeros((48, 64, 3), np.uint8))
        json_out = io.save_gains(out / "g.json", C.paper_gains())
    finally:
        os.umask(old)
    assert (out / "v.mp4").stat().st_mode & 0o777 == json_out.stat().st_mode & 0o777 == 0o644


@pytest.mark.slow
def test_force_overwrites_a_finished_run(tuned, tmp_path):
    out, cfg = tuned
    copy = tmp_path / "run"
    copy.mkdir()
    for name in ("tuned_gains.json", "checkpoint.npz"):
        (copy / name).write_bytes((out / name).read_bytes())
    # The fixture's own config: its programs are compiled already (the persistent cache reads them back).
    from tuning import load_tune_config

    summary = run_tune(load_tune_config(cfg), copy, progress=False, force=True)
    assert summary["steps_run"] == TINY["steps"]
    assert json.loads((copy / "tune_summary.json").read_text())["config_hash"] == json.loads(
        (out / "tune_summary.json").read_text())["config_hash"]


@pytest.mark.slow
def test_a_run_whose_validation_never_improves_warns_and_says_so_in_the_file(tuned, tmp_path, monkeypatch, capsys):
    """Gradient ascent (optax.sgd with a negative rate) never improves on
    the start: tune() warns (TuningWarning) and returns the start itself;
    jaxvs tune prints one warning line and records it in the gains file."""
    import functools

    import optax

    import tuning
    from tuning import TuningWarning

    config = TuneConfig(**TINY)
    ascent = optax.sgd(-0.5)  # one optimizer object: both runs share its compiled step
    with pytest.warns(TuningWarning, match="validation never improved"):
        res = tune(config, progress=False, optimizer=ascent)
    assert not res.improved and len(res.warnings) == 1
    np.testing.assert_array_equal(np.asarray(res.gains.lambda_), np.asarray(res.initial_gains.lambda_))
    vals = [v for _, v in res.history["val"]]
    assert min(vals[1:]) >= vals[0]
    monkeypatch.setattr(tuning, "tune", functools.partial(tune, optimizer=ascent))
    summary = run_tune(config, tmp_path / "run", progress=False)
    printed = capsys.readouterr().out
    assert sum(line.startswith("warning: validation never improved") for line in printed.splitlines()) == 1
    assert summary["validation_improved"] is False and summary["warnings"] == list(res.warnings)
    record = json.loads((tmp_path / "run" / "tuned_gains.json").read_text())
    assert record["metrics"]["validation_improved"] is False
    assert record["metrics"]["warnings"][0].startswith("validation never improved") and "WARNING" in record["notes"]
    # A run that improves records that too (the fixture's run).
    out, _ = tuned
    assert json.loads((out / "tuned_gains.json").read_text())["metrics"]["validation_improved"] is True

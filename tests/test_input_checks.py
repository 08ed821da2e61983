"""One-line errors (exit 2) at the CLI boundary, before any compute: JSON
caps, gains-file values, bad flags and outputs, fuzzed configs and numbers."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cli_checks import TINY, one_line_error as _one_line_error, tiny_config as _config
from jaxvs import cli, io
from jaxvs import control as C
from jaxvs.files import MAX_JSON_DEPTH, read_json


# ---------------------------------------------------------------- files and flags


def test_json_caps_give_one_line_errors(tmp_path, capsys):
    gains = tmp_path / "g.json"
    io.save_gains(gains, C.paper_gains())
    good = json.loads(gains.read_text())
    cases = {
        "digits": gains.read_text().replace('"schema_version": 2', '"schema_version": ' + "9" * 400),
        "nested deeper": '{"notes": ' + "[" * 100_000 + "]" * 100_000 + "}",
        "out of range": json.dumps(good).replace('"lambda_": [', '"lambda_": [1e999, ', 1),
    }
    for match, text in cases.items():
        gains.write_text(text)
        with pytest.raises(ValueError, match=match):
            io.load_gains(gains)
        code = cli.main(["evaluate", "--params", str(gains), "--out", str(tmp_path / "m.json")])
        assert match.split()[0] in _one_line_error(capsys, code)
    cfg = tmp_path / "deep.json"
    cfg.write_text("[" * (MAX_JSON_DEPTH + 1) + "]" * (MAX_JSON_DEPTH + 1))
    with pytest.raises(ValueError, match="nested deeper"):
        read_json(cfg, "tune config")
    cfg.write_text('{"seed": ' + "1" * 25 + "}")
    assert "digits" in _one_line_error(capsys, cli.main(["tune", "--config", str(cfg), "--out", str(tmp_path / "t")]))


def test_bad_flags_and_outputs_fail_before_any_compute(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    cases = [
        (["tune", "--config", _config(tmp_path), "--out", str(a_file)], "is a file"),
        (["tune", "--config", _config(tmp_path), "--out", str(a_file / "sub")], "cannot write"),
        (["simulate", "--out", str(a_file)], "is a file"),
        (["evaluate", "--out", str(tmp_path)], "is a folder"),
        (["tune", "--config", _config(tmp_path, duration=0.01), "--out", str(tmp_path / "t1")], "duration"),
        (["tune", "--config", _config(tmp_path, seed=2**64), "--out", str(tmp_path / "t2")], "seed"),
        (["tune", "--config", _config(tmp_path, devices=5), "--out", str(tmp_path / "t3")], "devices"),
    ]
    for argv, match in cases:
        assert match in _one_line_error(capsys, cli.main(argv)), argv
    for argv in (["evaluate", "--seed", "9" * 23], ["evaluate", "--duration", "0.01"], ["evaluate", "--runs", "0"],
                 ["bench", "--steps", "1"]):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code == 2
        assert "Traceback" not in capsys.readouterr().err


_json = st.recursive(st.none() | st.booleans() | st.integers(-10**30, 10**30) | st.floats(allow_nan=True)
                     | st.text(max_size=6), lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c, max_size=3),
                     max_leaves=5)


@settings(max_examples=40)
@given(st.dictionaries(st.sampled_from(sorted(TINY) + ["seed", "phi", "law", "switch", "controller", "sensing", "devices",
                                                       "float64", "weights", "learning_rate", "bogus"]), _json, max_size=3))
def test_fuzzed_tune_configs_exit_0_or_2_with_one_line(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("fuzz")
    (d / "cfg.json").write_text(json.dumps({**TINY, **data}, allow_nan=True))
    import contextlib
    import io as _io

    err = _io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(_io.StringIO()):
        code = cli.main(["tune", "--config", str(d / "cfg.json"), "--out", str(d / "out"), "--check"])
    assert code in (0, 2)
    text = err.getvalue().strip()
    assert "Traceback" not in text and (code == 0 or len(text.splitlines()) == 1)


_bad_numbers = st.one_of(st.integers(max_value=-1).map(str), st.integers(min_value=2**30 + 1).map(str),
                         st.sampled_from(["nan", "inf", "-inf", "", "1e999", "0x10", "1.5.2", "9" * 400, "0", "-0.0"]),
                         st.text(max_size=6).filter(lambda t: _not_a_number(t)))


def _not_a_number(text):
    try:
        float(text)
    except ValueError:
        return True
    return False


@settings(max_examples=60)
@given(st.sampled_from([("evaluate", "--seed"), ("evaluate", "--runs"), ("evaluate", "--duration"), ("simulate", "--seed"),
                        ("simulate", "--duration"), ("reproduce", "--seed"), ("reproduce", "--compare-runs"),
                        ("bench", "--steps"), ("bench", "--batches")]), _bad_numbers)
def test_fuzzed_numeric_flags_exit_2_before_running(flag, value):
    """Out-of-range, non-finite or non-numeric flag values are argparse
    errors (exit 2, one line), never a traceback or a run."""
    import contextlib
    import io as _io

    command, name = flag
    if name == "--compare-runs" and value in ("0", "-0.0") or (name != "--duration" and value == "0" and name == "--seed"):
        return  # valid values: 0 runs / seed 0
    err = _io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exc:
        cli.main([command, f"{name}={value}"])
    assert exc.value.code == 2
    text = err.getvalue()
    assert "Traceback" not in text and "error:" in text and len(text.strip().splitlines()) == 1


def test_what_once_raised_a_traceback_is_one_line_now(tmp_path, capsys):
    """The probes that crashed or printed a traceback (exit 2, one line, the flag named)."""
    import zipfile

    bad_npz = tmp_path / "joints.npz"
    np.savez(bad_npz, q=np.zeros((5, 6)))
    bad_npz.write_bytes(bad_npz.read_bytes()[:40])  # truncated
    video = tmp_path / "v.mkv"
    video.write_bytes(b"")
    huge = _config(tmp_path, train_runs=10**6, val_runs=2, test_runs=2, batch=2, duration=3600.0)
    ckpt = tmp_path / "ck"
    (ckpt / "checkpoint.npz").mkdir(parents=True)
    cases = [
        (["calibrate", "--images", str(tmp_path), "--board", "checkerboard:9x6:1e300"], "square side"),
        (["servo", "--video", str(video), "--params", "g.json", "--fps", "1e-9", "--out", str(tmp_path / "s")], "--fps"),
        (["tune", "--config", huge, "--out", str(tmp_path / "t"), "--check"], "--config"),
        (["tune", "--config", _config(tmp_path), "--out", str(ckpt), "--resume", "--check"], "checkpoint.npz there is a folder"),
        (["evaluate", "--compare", "--runs", "2", "--out", str(tmp_path / "m.png")], "written twice"),
        (["simulate", "--out", str(tmp_path) + "/\udcff"], "not valid UTF-8"),  # a non-UTF-8 byte in a Linux file name
    ]
    for argv, match in cases:
        try:
            code = cli.main(argv)
        except SystemExit as exc:  # argparse's own one-line error
            code = exc.code
        assert match in _one_line_error(capsys, code), argv
    from jaxvs.cli.servo import read_joints

    with pytest.raises(cli.CLIError, match="--joints: cannot read"):
        read_joints(bad_npz, 5, 6)
    assert zipfile.is_zipfile(bad_npz) is False


def test_camera_files_a_lens_cannot_have_are_refused():
    from jaxvs import camera as cam

    base = cam.paper_camera()
    good = cam.Camera(fx=375.0, fy=375.0, cx=320.0, cy=240.0, width=640, height=480, dist_coeffs=[-0.1, 0.02, 0.0, 0.0, 0.0])
    assert cam.plausibility_problem(good) is None and cam.plausibility_problem(base) is None
    # A mild k3 only changes the radius too much; the extreme ones fail several checks, and which comes
    # first depends on OpenCV's iterative undistortion (the round trip, the fold or the radius: any refuses).
    extreme = "radius|inverse|fold|into itself"
    for dist, match in (([0.0, 0.0, 0.0, 0.0, 5.0], "change the radius"), ([0.0, 0.0, 0.0, 0.0, 1000.0], extreme),
                        ([1e6, 0.0, 0.0, 0.0, 0.0], extreme), ([-0.9, 0.0, 0.0, 0.0, 0.0], extreme)):
        problem = cam.plausibility_problem(cam.Camera(fx=375.0, fy=375.0, cx=320.0, cy=240.0, width=640, height=480,
                                                      dist_coeffs=dist))
        assert problem is not None and __import__("re").search(match, problem), (dist, problem)
    assert "opposite signs" in cam.plausibility_problem(cam.Camera(fx=375.0, fy=-375.0, cx=320.0, cy=240.0))
    assert "px a side" in cam.plausibility_problem(cam.Camera(fx=0.6, fy=0.6, cx=0.5, cy=0.5, width=1, height=1))


def test_calibrate_counts_copied_views_once():
    from jaxvs.vision import Checkerboard
    from jaxvs.vision.camera_calibration import calibrate_camera

    board = Checkerboard(9, 6, 0.025)

    def detect(image):  # a board "found" in each image: two distinct views (by the image's value), each four times
        k = int(image[0, 0])
        pts = board.object_points()[:, :2] * 4000 + [100 + 7 * k, 80 + 3 * k]
        return pts.astype(np.float32), board.object_points()

    images = [np.full((480, 640), k % 2, np.uint8) for k in range(8)]
    board_like = type("B", (), {"detect": staticmethod(detect), "spec": staticmethod(board.spec)})()
    with pytest.raises(ValueError, match="found in 2 distinct views of 8 images.*the same view as another"):
        calibrate_camera(images, board_like, min_views=6)


def test_a_bad_matmul_precision_is_one_line_at_the_command_never_an_error_at_import(tmp_path, capsys, monkeypatch):
    import os
    import subprocess
    import sys

    from jaxvs import _precision

    env = dict(os.environ, JAXVS_MATMUL_PRECISION="tf32", JAX_PLATFORMS="cpu")
    imported = subprocess.run([sys.executable, "-c", "import jaxvs.sim, jaxvs.runtime"], env=env, capture_output=True,
                              text=True, timeout=300)
    assert imported.returncode == 0, imported.stderr[-2000:]
    monkeypatch.setenv("JAXVS_MATMUL_PRECISION", "tf32")
    with pytest.raises(ValueError, match="JAXVS_MATMUL_PRECISION must be one of"):
        _precision.matmul_precision()
    err = _one_line_error(capsys, cli.main(["evaluate", "--runs", "1", "--out", str(tmp_path / "m.json")]))
    assert "JAXVS_MATMUL_PRECISION" in err and "'tf32'" in err
    assert not (tmp_path / "m.json").exists()
    monkeypatch.setenv("JAXVS_MATMUL_PRECISION", "Default ")
    assert _precision.matmul_precision() is None  # XLA's own, case and spaces aside

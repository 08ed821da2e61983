"""From simulation to a real camera: camera files and calibration on
MuJoCo-rendered boards, the ArUco target (rendered texture, OpenCV
detection) and the sample-data walkthrough (the servo runtime replaying a
video of the rendered loop: tests/test_servo_replay.py)."""

import json
from pathlib import Path

import cv2
import jax
import numpy as np
import pytest

import jaxvs  # noqa: F401  (MUJOCO_GL before mujoco)
from jaxvs import camera as cam, camera_file
from jaxvs import cli
from jaxvs.vision import ArucoTarget, CharucoBoard, Checkerboard, SceneRenderer, parse_board
from jaxvs.vision.camera_calibration import calibrate_camera
from jaxvs.vision.pixel_noise import random_relative_poses
from jaxvs.vision.samples import SAMPLE_LENS, board_views

# A calibrated-looking wide-angle camera: non-square pixels, off-centre
# principal point, barrel distortion (~20 px at the corners), upright image (fx > 0).
TRUE = SAMPLE_LENS  # 640x480, k1 -0.28, the principal point off the centre


def _board_images(board, n, z_range, seed=2, tilt=35):
    return board_views(n, board=board, camera=TRUE, seed=seed, z_range=z_range, max_tilt_deg=tilt)


def _check_intrinsics(c, rel=0.005, px=1.0):
    assert abs(c.fx / TRUE.fx - 1) < rel and abs(c.fy / TRUE.fy - 1) < rel
    assert abs(c.cx - TRUE.cx) < px and abs(c.cy - TRUE.cy) < px


@pytest.fixture(scope="module")
def walkthrough(tmp_path_factory):
    """docs/real-camera.md's sample-data commands, in order, as typed, run
    once in a fresh folder: (that folder, what they printed)."""
    import contextlib
    import io as std_io
    import os
    import re
    import shlex

    text = (Path(__file__).parents[1] / "docs" / "real-camera.md").read_text()
    section = text[text.index("## Try it without a camera"):text.index("## 1. Calibrate")]
    lines = [ln for ln in re.findall(r"```bash\n(.*?)```", section, flags=re.S)[0].splitlines() if ln.strip()]
    assert [ln.split()[1] for ln in lines] == ["sample", "calibrate", "sample", "servo", "sample", "identify"]
    root, here, printed = tmp_path_factory.mktemp("walkthrough"), os.getcwd(), std_io.StringIO()
    os.chdir(root)
    try:
        with contextlib.redirect_stdout(printed):
            for line in lines:
                assert cli.main(shlex.split(line)[1:]) == 0, line
    finally:
        os.chdir(here)
    return root, printed.getvalue()


@pytest.mark.slow
def test_jaxvs_calibrate_recovers_the_rendering_camera(walkthrough, tmp_path, capsys):
    """Checkerboard images rendered by MuJoCo through a known lens (the
    pinhole render remapped through TRUE's distortion: `jaxvs sample calib`,
    the docs' walkthrough), calibrated back by `jaxvs calibrate`; then a
    ChArUco board through the library call."""
    root, printed = walkthrough
    board, images = Checkerboard(9, 6, 0.02), root / "runs" / "sample" / "calib" / "images"
    assert len(list(images.glob("view*.png"))) == 14
    out = root / "runs" / "sample" / "camera.json"
    c = camera_file.load_camera(out)
    _check_intrinsics(c)
    data = json.loads(out.read_text())
    assert data["schema"] == "jaxvs.camera" and data["calibration"]["views"] >= 12 and data["calibration"]["rms_px"] < 0.3
    # OpenCV's standard deviations, the coverage and the tilt range are reported, inside the bounds.
    report = data["calibration"]
    assert report["std"]["fx"] < 0.01 * c.fx and max(report["corner_std_px"].values()) < 1.0
    assert report["coverage"] > 0.5 and report["tilt_spread_deg"] > 10 and report["warnings"] == []
    assert "std: fx" in printed
    # The lens too: rays at the image edge land where TRUE puts them (to a pixel).
    xy = np.array([[-0.7, -0.5], [0.75, 0.55], [0.0, 0.6], [0.8, 0.0]])
    with jax.enable_x64(True):
        got = np.asarray(cam.project_points(c, np.c_[xy, np.ones(4)])[0])
        want = np.asarray(cam.project_points(TRUE, np.c_[xy, np.ones(4)])[0])
    assert np.max(np.abs(got - want)) < 1.0
    # ChArUco on the same renders is less accurate (measured over 4 seeds:
    # focal within 0.7 %, cy biased by 0.5-2.2 px; README), so a looser check.
    # Its corners cover 47 % of the image: with k3 free the fitted polynomial
    # folds before the image corners (refused: the lens would not map the
    # image into itself), so k3 is held at zero.
    charuco = CharucoBoard(8, 6, 0.03, 0.0225)
    views = _board_images(charuco, 14, (0.28, 0.42), seed=0, tilt=40)
    with pytest.raises(ValueError, match="do not map the image into itself.*--fix-k3"):
        calibrate_camera(views, charuco)
    result = calibrate_camera(views, charuco, fix_k3=True)
    _check_intrinsics(result.camera, rel=0.01, px=3.0)
    assert len(result.views) >= 8 and result.rms_px < 0.5
    # Bad input: a board spec, too few views, an unreadable image, an empty folder.
    with pytest.raises(ValueError, match="--board"):
        parse_board("checkerboard:9x6")
    few = tmp_path / "few"
    few.mkdir()
    for i in range(3):
        (few / f"v{i}.png").write_bytes((images / f"view{i:02d}.png").read_bytes())
    assert cli.main(["calibrate", "--images", str(few), "--board", board.spec(), "--out", str(tmp_path / "c2.json")]) == 2
    assert "at least 6 views" in capsys.readouterr().err
    (few / "broken.png").write_bytes(b"not a png")
    assert cli.main(["calibrate", "--images", str(few), "--board", board.spec(), "--out", str(tmp_path / "c2.json")]) == 2
    assert "cannot read" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli.main(["calibrate", "--images", str(empty), "--board", board.spec(), "--out", str(tmp_path / "c2.json")]) == 2
    assert "no image files" in capsys.readouterr().err
    assert not (tmp_path / "c2.json").exists()
    # A board that is not in the images: none found.
    with pytest.raises(ValueError, match="found in 0 distinct views of"):
        calibrate_camera([cv2.imread(str(images / "view00.png"))] * 6, Checkerboard(7, 5, 0.02))


@pytest.mark.slow
def test_calibrate_refuses_views_that_cannot_determine_the_camera(tmp_path, capsys):
    """The view sets on which calibration used to exit 0 with a wrong camera
    (8 copies of one view: fx 1206 / fy 1643 for 500; fronto-parallel views;
    a board far and central only: k2 0.6, k3 -3) exit 2 with one line."""
    board = Checkerboard(9, 6, 0.02)
    one = _board_images(board, 1, (0.3, 0.5))[0]
    sets = {"copies": ([one] * 8, "1 distinct views of 8 images"),  # counted once: too few views
            "fronto": (_board_images(board, 8, (0.3, 0.5), seed=3, tilt=0.5), "orientation spans"),
            "central": ([r for r in _central_views(board)], ("moves the image corners", "has a std of"))}
    for name, (images, reason) in sets.items():
        folder = tmp_path / name
        folder.mkdir()
        for i, im in enumerate(images):
            cv2.imwrite(str(folder / f"v{i}.png"), im[:, :, ::-1])
        out = tmp_path / f"{name}.json"
        assert cli.main(["calibrate", "--images", str(folder), "--board", board.spec(), "--out", str(out)]) == 2, name
        err = capsys.readouterr().err.strip()
        reasons = (reason,) if isinstance(reason, str) else reason  # central views fail one check or the other
        assert len(err.splitlines()) == 1 and any(r in err for r in reasons), (name, err)
        assert name == "copies" or "cannot determine the camera" in err, (name, err)
        assert not out.exists()
    # --fix-k3 holds k3 at zero (the good set still calibrates).
    good = calibrate_camera(_board_images(board, 12, (0.3, 0.5)), board, fix_k3=True, fix_tangential=True)
    assert good.camera.dist_coeffs[4] == 0 and good.camera.dist_coeffs[2] == good.camera.dist_coeffs[3] == 0
    assert "k3" not in good.std and good.fixed == ("k3", "p1", "p2")


def _central_views(board):
    poses = random_relative_poses(TRUE, board.points_obj, 9, seed=4, z_range=(0.75, 0.9), max_in_plane_deg=20,
                                  max_tilt_deg=30, margin_px=200)
    with SceneRenderer(TRUE, target=board, seed=4) as r:
        return [r.render_relative(p) for p in poses]


def test_implausible_camera_files_are_refused(tmp_path, capsys):
    """A focal length in metres, a degenerate one, a principal point off the
    image, a distortion that folds the image: load_camera, tune --check and
    simulate refuse each (jaxvs.camera.plausibility_problem)."""
    good = json.loads(camera_file.save_camera(tmp_path / "c.json", TRUE).read_text())
    cases = {"metres": dict(fx=-0.0036, fy=-0.0036), "tiny": dict(fx=1e-300, fy=1e-300), "off": dict(cx=900.0),
             "fold": dict(dist_coeffs=[0.0, 0.6, 0.0, 0.0, -3.0]), "aspect": dict(fy=1000.0)}
    for name, change in cases.items():
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({**good, **change}))
        with pytest.raises(ValueError, match="implausible camera"):
            camera_file.load_camera(path)
        for argv in (["tune", "--check", "--camera", str(path), "--out", str(tmp_path / "t")],
                     ["simulate", "--camera", str(path), "--out", str(tmp_path / "s")]):
            assert cli.main(argv) == 2, (name, argv)
            assert "implausible camera" in capsys.readouterr().err
    assert cam.plausibility_problem(TRUE) is None and cam.plausibility_problem(cam.paper_camera()) is None


def test_camera_files_round_trip_and_bad_files_raise(tmp_path):
    path = camera_file.save_camera(tmp_path / "c.json", TRUE, calibration={"rms_px": 0.1})
    back = camera_file.load_camera(path)
    for k in ("fx", "fy", "cx", "cy"):
        assert float(getattr(back, k)) == float(getattr(TRUE, k))
    np.testing.assert_array_equal(back.dist_coeffs, TRUE.dist_coeffs)
    assert camera_file.load_camera(camera_file.save_camera(tmp_path / "p.json", cam.paper_camera())).dist_coeffs is None  # pinhole
    good = json.loads(path.read_text())
    for change, match in ((dict(schema="jaxvs.gains"), "schema"), (dict(fx=float("nan")), "non-finite"), (dict(fx=0.0), "fx"),
                          (dict(width=0), "width"), (dict(dist_coeffs=[0.1, 0.2]), "dist_coeffs"), (dict(bogus=1), "unknown"),
                          (dict(schema_version=2), "schema_version"), (dict(pixel_convention="index"), "pixel_convention")):
        (tmp_path / "bad.json").write_text(json.dumps({**good, **change}))
        with pytest.raises(ValueError, match=match):
            camera_file.load_camera(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError):
        camera_file.load_camera(tmp_path / "missing.json")
    from tuning import TuneConfig

    with pytest.raises(ValueError, match="TuneConfig.camera"):
        TuneConfig(camera=str(tmp_path / "bad.json"))
    assert cli.main(["tune", "--check", "--camera", str(path), "--out", str(tmp_path / "t")]) == 0
    for argv in (["evaluate", "--camera", str(tmp_path / "bad.json"), "--out", str(tmp_path / "m.json")],
                 ["simulate", "--camera", str(tmp_path / "missing.json"), "--out", str(tmp_path / "s")],
                 ["simulate", "--camera", str(path), "--resolution", "320x240", "--out", str(tmp_path / "s")],
                 ["tune", "--check", "--camera", str(tmp_path / "bad.json"), "--out", str(tmp_path / "t2")]):
        assert cli.main(argv) == 2, argv
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("dictionary", ["DICT_4X4_50", "DICT_APRILTAG_36h11"])  # ArUco, and --target apriltag's
def test_aruco_marker_is_rendered_detected_and_masked_never_guessed(dictionary):
    t = ArucoTarget(dictionary=dictionary)
    np.testing.assert_allclose(t.points_obj, np.asarray(cam.square_target(0.08), np.float64), atol=1e-8)
    c = cam.paper_camera(pixel_pitch=cam.PAPER_PIXEL_PITCH * 2, width=320, height=240)
    poses = random_relative_poses(c, t.points_obj, 10, seed=4, z_range=(0.15, 0.3))
    worst = 0.0
    with SceneRenderer(c, target=t, seed=0) as r:
        for p in poses:
            det = t.detect(r.render_relative(p), c)
            with jax.enable_x64(True):
                want = np.asarray(cam.project(c, p, t.points_obj)[0])
            assert det.visible.all() and not det.ambiguous.any()
            worst = max(worst, float(np.max(np.abs(det.pixels - want))))
        assert worst < 1.0  # README: 0.3 px RMS at 640x480 (python -m benchmarks.pixel_noise --target aruco)
        hidden = t.detect(r.render_relative(poses[0], hidden=(0,)), c)  # occluded: the whole marker
        assert not hidden.visible.any() and np.all(np.isnan(hidden.pixels))
        edge = np.array([0.0, 0.0, 0.25, 0.0, 0.0, 0.0])
        edge[0] = edge[2] * (c.width / 2) / abs(float(c.fx))  # the marker's centre on the image border: half out
        cut = t.detect(r.render_relative(edge), c)
        assert not cut.visible.any() and np.all(np.isnan(cut.pixels))
        other = ArucoTarget(marker_id=7, dictionary=dictionary).detect(r.render_relative(poses[0]), c)  # another id
        assert not other.visible.any()
    with pytest.raises(ValueError, match="marker_id"):
        ArucoTarget(marker_id=50)
    with pytest.raises(ValueError, match="dictionary"):
        ArucoTarget(dictionary="DICT_9X9_1")
    with pytest.raises(ValueError, match="image is 320x240"):
        t.detect(np.zeros((240, 320, 3), np.uint8), cam.paper_camera())


@pytest.mark.slow
def test_the_sample_data_walkthrough_runs_as_written(walkthrough, tmp_path, capsys):
    """docs/real-camera.md's sample-data commands (the fixture runs them as
    typed): sample wrote the lens it rendered through, servo tracks the
    sample video on every frame, identify finds the sample cell."""
    from jaxvs.identify import IdentifiedModel
    from jaxvs.vision.samples import SAMPLE_CELL

    root, printed = walkthrough
    sample = root / "runs" / "sample"
    assert "next: jaxvs calibrate --images runs/sample/calib/images --board checkerboard:9x6:0.02" in printed
    assert camera_file.camera_fields(camera_file.load_camera(sample / "calib" / "true_camera.json")) == camera_file.camera_fields(TRUE)
    # servo: every frame of the 1 s video tracked.
    statuses = [c["status"] for c in json.loads((sample / "servo" / "commands.json").read_text())["commands"]]
    assert len(statuses) == 30 and set(statuses) == {"tracking"}
    # identify: every parameter, each within 3.5 half-widths of the truth (sigma within 10 %).
    model = IdentifiedModel.load(sample / "model.json")
    truth = {"focal_error": SAMPLE_CELL["focal_error"],
             **dict(zip(("mount_x", "mount_y", "mount_z", "mount_roll", "mount_pitch", "mount_yaw"), SAMPLE_CELL["mount_error"])),
             "latency": 1 + SAMPLE_CELL["extra_latency"], "servo_time_constant": 0.05 * SAMPLE_CELL["servo_lag_scale"]}
    assert model.unidentifiable() == []
    for k, v in truth.items():
        p = model[k]
        assert abs(p.value - v) <= max(3.5 * (p.high - p.low) / 2, 1e-9), (k, p, v)
    assert abs(model["pixel_sigma"].value / 0.12 - 1) < 0.1
    assert cli.main(["sample", "calib", "--views", "2", "--out", str(tmp_path / "few")]) == 2
    assert "--views must be from 3 to 200" in capsys.readouterr().err

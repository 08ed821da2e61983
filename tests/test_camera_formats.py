"""Camera files of the field (jaxvs.camera_formats): OpenCV's calibration
YAML / XML and ROS CameraInfo YAML, checked against files written by
cv2.FileStorage and a ROS sample, and against cv2.projectPoints."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from jaxvs import camera as cam, camera_file

K = np.array([[512.5, 0.0, 321.25], [0.0, 508.0, 236.75], [0.0, 0.0, 1.0]])
DIST = np.array([-0.21, 0.05, 0.0012, -0.0007, 0.01])
ROS_SAMPLE = Path(__file__).parent / "golden" / "files" / "ros_camera_info.yaml"


def _opencv_file(path, K=K, dist=DIST, size=(640, 480), **extra):
    """A camera file as OpenCV's own writer makes it (cv2.FileStorage, as its calibration sample)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", np.asarray(dist)[None])
    for key, value in extra.items():
        fs.write(key, value)
    fs.release()
    return path


@pytest.mark.parametrize("suffix", [".yaml", ".xml"])
def test_an_opencv_calibration_file_loads_with_the_principal_point_shifted_by_half_a_pixel(tmp_path, suffix):
    camera = camera_file.load_camera(_opencv_file(tmp_path / f"calib{suffix}"))
    assert (camera.width, camera.height) == (640, 480)
    assert (float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)) == (512.5, 508.0, 321.75, 237.25)
    np.testing.assert_array_equal(np.asarray(camera.dist_coeffs), DIST)
    # The same points land where OpenCV projects them with the file's own K and D, + 0.5 px (jaxvs' pixels
    # are continuous). jaxvs projects in float32: a coordinate of ~600 px rounds at 2^-24 x 600 = 4e-5 px, and
    # the distortion polynomial and the division by z add a few such roundings; 1e-3 px bounds them.
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.08, 0.08, (50, 2)), rng.uniform(0.2, 0.5, 50)])
    ours, _ = cam.project_points(camera, pts)
    theirs, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, DIST)
    np.testing.assert_allclose(np.asarray(ours, np.float64), theirs[:, 0] + 0.5, atol=1e-3)


def test_a_ros_camera_info_file_loads():
    camera = camera_file.load_camera(ROS_SAMPLE)
    assert (camera.width, camera.height) == (640, 480)
    np.testing.assert_allclose([camera.fx, camera.fy, camera.cx, camera.cy],
                               [430.215550, 430.531693, 306.691343 + 0.5, 227.224800 + 0.5], rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(camera.dist_coeffs), [-0.337586, 0.111145, -0.000264, -0.000564, 0.0], atol=1e-12)


def test_cameras_are_written_as_opencv_and_ros_read_them(tmp_path):
    camera = camera_file.load_camera(_opencv_file(tmp_path / "calib.yaml"))
    for fmt, name in (("opencv", "out.yml"), ("opencv", "out.xml"), ("ros", "out.yaml")):
        path = camera_file.save_camera(tmp_path / name, camera, format=fmt)
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)  # read back by OpenCV, not by jaxvs
        node = fs.getNode("camera_matrix")
        got = node.mat() if fmt == "opencv" else np.array([node.getNode("data").at(i).real() for i in range(9)]).reshape(3, 3)
        assert fs.getNode("image_width").real() == 640 and fs.getNode("image_height").real() == 480
        fs.release()
        np.testing.assert_allclose(got, K, rtol=0, atol=1e-12)
        again = camera_file.load_camera(path)
        assert (float(again.cx), float(again.fx)) == (float(camera.cx), float(camera.fx))
    # The paper's camera (negative focal lengths: the flipped image) has no OpenCV or ROS equivalent.
    for fmt in ("opencv", "ros"):
        with pytest.raises(ValueError, match="positive focal lengths"):
            camera_file.save_camera(tmp_path / "paper.yaml", cam.paper_camera(), format=fmt)
    assert not (tmp_path / "paper.yaml").exists()
    with pytest.raises(ValueError, match="format must be one of"):
        camera_file.save_camera(tmp_path / "x.yaml", camera, format="matlab")
    with pytest.raises(ValueError, match="ROS camera file is YAML"):
        camera_file.save_camera(tmp_path / "x.xml", camera, format="ros")
    with pytest.raises(ValueError, match="a jaxvs camera file is JSON"):
        camera_file.save_camera(tmp_path / "x.yaml", camera, format="jaxvs")
    # By default the suffix picks the format: YAML is OpenCV's, which OpenCV reads.
    default = camera_file.save_camera(tmp_path / "by_suffix.yaml", camera)
    assert not cv2.FileStorage(str(default), cv2.FILE_STORAGE_READ).getNode("camera_matrix").empty()


def test_camera_files_of_the_field_that_are_not_one_camera_are_refused(tmp_path):
    cases = [
        (_opencv_file(tmp_path / "skew.yaml", K=np.array([[500.0, 3.0, 320], [0, 500, 240], [0, 0, 1]])), "no skew"),
        (_opencv_file(tmp_path / "metres.yaml", K=np.array([[0.004, 0, 320], [0, 0.004, 240], [0, 0, 1]])), "implausible"),
        (_opencv_file(tmp_path / "eight.yaml", dist=[0.1, 0.01, 0, 0, 0, 0.2, 0, 0]), "only OpenCV's first five"),
        (_opencv_file(tmp_path / "size.yaml", size=(0, 480)), "image_width and image_height"),
        (_opencv_file(tmp_path / "model.yaml", distortion_model="rational_polynomial"), "distortion_model"),
    ]
    (tmp_path / "nok.yaml").write_text("%YAML:1.0\nimage_width: 640\nimage_height: 480\n")
    cases.append((tmp_path / "nok.yaml", "camera_matrix must be a 3x3"))
    (tmp_path / "junk.yaml").write_text("{{{ not yaml")
    cases.append((tmp_path / "junk.yaml", "invalid camera file"))
    for path, match in cases:
        with pytest.raises(ValueError, match=match):
            camera_file.load_camera(path)
    with pytest.raises(FileNotFoundError):
        camera_file.load_camera(tmp_path / "none.yaml")

"""Printed targets for the image path: an ArUco marker (the servo's target)
and calibration boards (checkerboard, ChArUco), through OpenCV's ``cv2.aruco``.

Each target knows its feature points in its own frame, the image a printer
(or MuJoCo, as a texture) puts on the target plane, and how to find those
points in a camera image. The target plane is z = 0; the camera sees it
from the -z side (like the disc target of ``jaxvs.robot.mjcf``), the
texture's right and down are the target's +x and +y.

ArUco: the feature points are the marker's four outer corners in OpenCV's
order (top-left, top-right, bottom-right, bottom-left of the printed
marker) = (-s, -s), (+s, -s), (+s, +s), (-s, +s) with s = side / 2: the
corners of [`jaxvs.camera.square_target`][jaxvs.camera.square_target] in its order, so the 8 cm
marker has the same model points (and the analytic loop the same numbers)
as the default 8 cm disc square. Detection: ``cv2.aruco.ArucoDetector`` with
sub-pixel corner refinement; the marker's identity is its id. A marker not
found, found twice, or with a corner within ``border_px`` of the image edge
(partly outside) is masked (all four corners not visible, pixels NaN):
never guessed.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from .. import camera as camera_mod
from .._validate import check_int, check_positive

__all__ = ["ArucoTarget", "Checkerboard", "CharucoBoard", "parse_board", "aruco_dictionary", "DEFAULT_DICTIONARY"]

#: The default ArUco dictionary: 4x4 bits, 50 markers (the most robust at low resolution).
DEFAULT_DICTIONARY = "DICT_4X4_50"


def aruco_dictionary(name: str):
    """OpenCV's predefined ArUco dictionary ``name`` (e.g. ``"DICT_4X4_50"``)."""
    import cv2

    if not isinstance(name, str) or not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise ValueError(f"dictionary: unknown ArUco dictionary {name!r}; choose one of {known}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _dictionary_bits(dictionary) -> int:
    return int(dictionary.markerSize)


def _texture_png(gray: np.ndarray) -> bytes:
    import cv2

    ok, png = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(gray), cv2.COLOR_GRAY2RGB))
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
        raise RuntimeError("cannot encode the target texture")
    return png.tobytes()


def _gray(image, camera=None) -> np.ndarray:
    import cv2

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise ValueError(f"image must be an (H, W) or (H, W, 3) uint8 array, got shape {image.shape} dtype {image.dtype}")
    if camera is not None and image.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"image is {image.shape[1]}x{image.shape[0]} but the camera is {camera.width}x{camera.height}")
    if image.ndim == 2:
        return image
    return cv2.cvtColor(image[..., :3], cv2.COLOR_RGB2GRAY)


@dataclasses.dataclass(frozen=True)
class ArucoTarget:
    """One ArUco marker: ``marker_id`` of ``dictionary``, ``side`` [m] the
    black square's side (default 8 cm, the disc target's square)."""

    marker_id: int = 0
    side: float = camera_mod.DEFAULT_TARGET_SIDE
    dictionary: str = DEFAULT_DICTIONARY
    #: Pixels of the texture per marker bit (the printed resolution).
    texture_px_per_bit: int = 40

    kind = "aruco"

    def __post_init__(self):
        check_int("marker_id", self.marker_id, minimum=0)
        check_positive("side", self.side)
        check_int("texture_px_per_bit", self.texture_px_per_bit, minimum=4)
        d = aruco_dictionary(self.dictionary)
        if self.marker_id >= d.bytesList.shape[0]:
            raise ValueError(f"marker_id must be < {d.bytesList.shape[0]} for {self.dictionary}, got {self.marker_id}")

    @property
    def points_obj(self) -> np.ndarray:
        """The four corners (4, 3) [m]: (-s, -s), (+s, -s), (+s, +s), (-s, +s)."""
        return np.asarray(camera_mod.square_target(self.side), np.float64)

    @property
    def n_points(self) -> int:
        return 4

    def _bits(self) -> int:
        return _dictionary_bits(aruco_dictionary(self.dictionary)) + 2  # the data bits and a 1-bit black border

    def texture(self) -> np.ndarray:
        """The printed marker (uint8 gray) with a white quiet zone one bit wide."""
        import cv2

        b, ppb = self._bits(), self.texture_px_per_bit
        img = cv2.aruco.generateImageMarker(aruco_dictionary(self.dictionary), self.marker_id, b * ppb, borderBits=1)
        return cv2.copyMakeBorder(img, ppb, ppb, ppb, ppb, cv2.BORDER_CONSTANT, value=255)

    @property
    def texture_half_size(self) -> tuple[float, float]:
        """Half the printed size (x, y) [m], quiet zone included."""
        h = self.side / 2.0 * (self._bits() + 2) / self._bits()
        return (h, h)

    def texture_png(self) -> bytes:
        return _texture_png(self.texture())

    def detector(self):
        """An ``ArucoDetector`` for this dictionary with sub-pixel corner refinement."""
        import cv2

        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 4
        params.cornerRefinementMinAccuracy = 0.01
        params.cornerRefinementMaxIterations = 50
        return cv2.aruco.ArucoDetector(aruco_dictionary(self.dictionary), params)

    def detect(self, image, camera, *, detector=None, border_px: float = 2.0):
        """Find the marker in an image: a [`jaxvs.vision.Detection`][jaxvs.vision.features.Detection] of
        its 4 corners in the jaxvs camera's pixels (all masked if the marker is
        not found, found more than once, or touches the image border)."""
        from .features import Detection
        from .render import image_to_model_pixels

        gray = _gray(image, camera)
        corners, ids, _ = (detector or self.detector()).detectMarkers(gray)
        pix_img = np.full((4, 2), np.nan)
        visible = np.zeros(4, bool)
        ambiguous = np.zeros(4, bool)
        area = np.zeros(4)
        found = [] if ids is None else [c.reshape(4, 2) for c, i in zip(corners, ids.reshape(-1)) if int(i) == self.marker_id]
        if len(found) > 1:
            ambiguous[:] = True
        elif len(found) == 1:
            c = found[0].astype(np.float64) + 0.5  # index coordinates -> continuous
            H, W = gray.shape
            inside = np.all((c[:, 0] > border_px) & (c[:, 0] < W - border_px) & (c[:, 1] > border_px) & (c[:, 1] < H - border_px))
            if inside:
                pix_img, visible[:] = c, True
                x, y = c[:, 0], c[:, 1]
                area[:] = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        return Detection(pixels=image_to_model_pixels(camera, pix_img), pixels_image=pix_img, visible=visible,
                         ambiguous=ambiguous, area=area)


#: A board's square side [m]: a printed board's, from a millimetre to a metre.
BOARD_SQUARE_RANGE = (1e-3, 1.0)


def _check_board_size(name: str, value: float) -> None:
    lo, hi = BOARD_SQUARE_RANGE
    if not lo <= float(value) <= hi:
        raise ValueError(f"{name} must be a board's square side in metres, {lo:g} to {hi:g}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class Checkerboard:
    """A chessboard of ``cols`` x ``rows`` *inner* corners (OpenCV's pattern
    size) and ``square`` [m] squares, with a white margin one square wide."""

    cols: int = 9
    rows: int = 6
    square: float = 0.02
    texture_px_per_square: int = 48

    kind = "checkerboard"

    def __post_init__(self):
        check_int("cols", self.cols, minimum=3)
        check_int("rows", self.rows, minimum=3)
        check_positive("square", self.square)
        _check_board_size("square", self.square)
        check_int("texture_px_per_square", self.texture_px_per_square, minimum=8)

    def object_points(self) -> np.ndarray:
        """The inner corners (rows * cols, 3) [m] in OpenCV's row-major order."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        return np.stack([i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)], -1)

    @property
    def points_obj(self) -> np.ndarray:
        """The inner corners (rows * cols, 3) [m] in the target frame (centred on the print)."""
        return self.object_points() - np.array([(self.cols - 1) * self.square / 2.0, (self.rows - 1) * self.square / 2.0, 0.0])

    def texture(self) -> np.ndarray:
        n = self.texture_px_per_square
        sq = (np.add.outer(np.arange(self.rows + 1), np.arange(self.cols + 1)) % 2 == 0)
        board = np.where(np.kron(sq, np.ones((n, n), bool)), 0, 255).astype(np.uint8)
        return np.pad(board, n, constant_values=255)

    @property
    def texture_half_size(self) -> tuple[float, float]:
        return ((self.cols + 3) * self.square / 2.0, (self.rows + 3) * self.square / 2.0)

    def texture_png(self) -> bytes:
        return _texture_png(self.texture())

    def detect(self, image):
        """(image points (N, 2) in OpenCV index coordinates, object points (N, 3)) or None."""
        import cv2

        gray = _gray(image)
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(gray, (self.cols, self.rows), flags=flags)
        if not found:
            return None
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3))
        return corners.reshape(-1, 2).astype(np.float64), self.object_points()

    def spec(self) -> str:
        return f"checkerboard:{self.cols}x{self.rows}:{self.square:g}"


@dataclasses.dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board of ``cols`` x ``rows`` squares (``square`` [m]) with
    ArUco markers of side ``marker`` [m] in the white squares."""

    cols: int = 7
    rows: int = 5
    square: float = 0.03
    marker: float = 0.022
    dictionary: str = DEFAULT_DICTIONARY
    texture_px_per_square: int = 60

    kind = "charuco"

    def __post_init__(self):
        check_int("cols", self.cols, minimum=3)
        check_int("rows", self.rows, minimum=3)
        check_positive("square", self.square)
        check_positive("marker", self.marker)
        _check_board_size("square", self.square)
        if self.marker >= self.square:
            raise ValueError(f"marker ({self.marker}) must be smaller than square ({self.square})")
        check_int("texture_px_per_square", self.texture_px_per_square, minimum=16)
        aruco_dictionary(self.dictionary)

    def board(self):
        import cv2

        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, aruco_dictionary(self.dictionary))

    @property
    def points_obj(self) -> np.ndarray:
        """The chessboard corners (N, 3) [m] in the target frame (centred on the print)."""
        corners = np.asarray(self.board().getChessboardCorners(), np.float64)
        return corners - np.array([self.cols * self.square / 2.0, self.rows * self.square / 2.0, 0.0])

    def texture(self) -> np.ndarray:
        n = self.texture_px_per_square
        return self.board().generateImage((self.cols * n + 2 * n, self.rows * n + 2 * n), marginSize=n, borderBits=1)

    @property
    def texture_half_size(self) -> tuple[float, float]:
        return ((self.cols + 2) * self.square / 2.0, (self.rows + 2) * self.square / 2.0)

    def texture_png(self) -> bytes:
        return _texture_png(self.texture())

    def detect(self, image, *, min_corners: int = 6):
        """(image points (N, 2) in OpenCV index coordinates, object points (N, 3)) or None."""
        import cv2

        gray = _gray(image)
        board = self.board()
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
        if ids is None or len(ids) < min_corners:
            return None
        obj = np.asarray(board.getChessboardCorners(), np.float64)[ids.reshape(-1)]
        return corners.reshape(-1, 2).astype(np.float64), obj

    def spec(self) -> str:
        return f"charuco:{self.cols}x{self.rows}:{self.square:g}:{self.marker:g}:{self.dictionary}"


_BOARD_RE = re.compile(r"^(checkerboard|charuco):(\d+)x(\d+):([0-9.eE+-]+)(?::([0-9.eE+-]+))?(?::(DICT_\w+))?$")


def parse_board(spec: str):
    """A board from its spec: ``checkerboard:COLSxROWS:SQUARE`` (inner corners,
    square side [m]) or ``charuco:COLSxROWS:SQUARE:MARKER[:DICT]`` (squares,
    square and marker sides [m], default dictionary DICT_4X4_50)."""
    m = _BOARD_RE.match(str(spec).strip())
    if not m:
        raise ValueError(f"--board: expected checkerboard:COLSxROWS:SQUARE_M or charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT_...], "
                         f"got {spec!r}")
    kind, cols, rows, square, marker, dictionary = m.groups()
    try:
        if kind == "checkerboard":
            if marker or dictionary:
                raise ValueError("a checkerboard has no marker size or dictionary")
            return Checkerboard(int(cols), int(rows), float(square))
        if marker is None:
            raise ValueError("a ChArUco board needs the marker side: charuco:COLSxROWS:SQUARE_M:MARKER_M")
        return CharucoBoard(int(cols), int(rows), float(square), float(marker), dictionary or DEFAULT_DICTIONARY)
    except ValueError as exc:
        raise ValueError(f"--board {spec!r}: {exc}") from exc

"""The image in the loop: MuJoCo offscreen rendering of the camera view and
OpenCV marker extraction (not batched, not differentiable; the analytic
projection in [`jaxvs.camera`][jaxvs.camera] is the fast model of it)."""

from .render import (
    DEFAULT_BLUR as DEFAULT_BLUR,
    DEFAULT_SENSOR_NOISE as DEFAULT_SENSOR_NOISE,
    SceneRenderer as SceneRenderer,
    check_render_camera as check_render_camera,
    lens_map as lens_map,
    image_to_model_pixels as image_to_model_pixels,
    model_to_image_pixels as model_to_image_pixels,
)
from .features import Detection as Detection, detect_markers as detect_markers
from .targets import (
    ArucoTarget as ArucoTarget,
    CharucoBoard as CharucoBoard,
    Checkerboard as Checkerboard,
    aruco_dictionary as aruco_dictionary,
    parse_board as parse_board,
)
from .loop import (
    RenderedRun as RenderedRun,
    VideoWriter as VideoWriter,
    draw_overlay as draw_overlay,
    occlusion_schedule as occlusion_schedule,
    rollout_rendered as rollout_rendered,
)
from .pixel_noise import (
    measure_pixel_error as measure_pixel_error,
    plot_pixel_error as plot_pixel_error,
    random_relative_poses as random_relative_poses,
    summarize_pixel_error as summarize_pixel_error,
)
from .capture import FrameSource as FrameSource, read_timestamps as read_timestamps
from .handeye import HandEye as HandEye, calibrate_hand_eye as calibrate_hand_eye

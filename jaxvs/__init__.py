"""jaxvs: differentiable position-based visual servoing with sliding-mode control."""

import os as _os
import sys as _sys

# MuJoCo picks its OpenGL backend when it is first imported; offscreen
# rendering (jaxvs.vision) on a machine without a display needs EGL. Respect
# a user's choice, and only on Linux (EGL is the headless backend there).
if _sys.platform.startswith("linux") and "mujoco" not in _sys.modules:
    _os.environ.setdefault("MUJOCO_GL", "egl")

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("jaxvs")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from . import camera as camera
from . import geometry as geometry
from .camera import Camera as Camera, paper_camera as paper_camera, project as project

__all__ = ["__version__", "camera", "geometry", "Camera", "paper_camera", "project"]

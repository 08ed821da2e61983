"""jaxvs: differentiable position-based visual servoing with sliding-mode control."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("jaxvs")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from . import camera as camera
from . import geometry as geometry
from .camera import Camera as Camera, paper_camera as paper_camera, project as project

__all__ = ["__version__", "camera", "geometry", "Camera", "paper_camera", "project"]

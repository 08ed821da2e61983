"""jaxvs: differentiable position-based visual servoing with sliding-mode control.

Importing the package imports no JAX: its subpackages (``jaxvs.sim``,
``jaxvs.control``, ...) do, and the names below load their module on
first use. ``jaxvs.names`` (the built-in choices) and the command line's
``--help`` need nothing more.
"""

import importlib as _importlib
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

__all__ = ["__version__", "camera", "geometry", "Camera", "paper_camera", "project"]

#: The package's names and the module each comes from (loaded on first use).
_LAZY = {"camera": ("jaxvs.camera", None), "geometry": ("jaxvs.geometry", None), "Camera": ("jaxvs.camera", "Camera"),
         "paper_camera": ("jaxvs.camera", "paper_camera"), "project": ("jaxvs.camera", "project")}


def __getattr__(name):
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = _importlib.import_module(module)
        return value if attr is None else getattr(value, attr)
    raise AttributeError(f"module 'jaxvs' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

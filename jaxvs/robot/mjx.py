"""MuJoCo MJX backend: the same robot's forward kinematics from the MJCF asset.

``make_forward_kinematics("mjx")`` returns a pure, vmappable ``q -> T_world_camera``
computed by ``mjx.kinematics`` on ``assets/rv2aj_gantry.xml``; ``"dh"``
returns the DH chain of `.kinematics`. The two agree to float precision
(tests compare both with MuJoCo's C engine), so the closed loop can switch.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp

from .._validate import check_choice
from . import kinematics
from .mjcf import ASSET

__all__ = ["BACKENDS", "load_model", "mjx_forward_kinematics", "make_forward_kinematics", "CAMERA_SITE"]

BACKENDS = ("dh", "mjx")
CAMERA_SITE = "camera_optical"


def load_model(path: str | Path | None = None):
    """(mujoco.MjModel, mjx.Model) from an MJCF file (default the bundled asset).

    Raises FileNotFoundError for a missing path and ValueError for a file
    MuJoCo cannot parse or that lacks the camera site or the 6 joints."""
    import mujoco
    from mujoco import mjx

    path = Path(ASSET if path is None else path)
    if not path.is_file():
        raise FileNotFoundError(f"MJCF asset not found: {path}")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise ValueError(f"cannot load MJCF asset {path}: {exc}") from exc
    if model.nq != 6:
        raise ValueError(f"MJCF asset {path} must have 6 joint coordinates (gantry + 5 arm joints), has {model.nq}")
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, CAMERA_SITE) < 0:
        raise ValueError(f"MJCF asset {path} has no site named {CAMERA_SITE!r}")
    return model, mjx.put_model(model)


@functools.lru_cache(maxsize=4)
def _cached(path: str):
    return load_model(path)


def mjx_forward_kinematics(mjx_model, site_id: int, q):
    """Camera-site pose (4, 4) in the world for q (6,), through ``mjx.kinematics``."""
    from mujoco import mjx

    data = mjx.make_data(mjx_model)
    data = data.replace(qpos=jnp.asarray(q, data.qpos.dtype))
    data = mjx.kinematics(mjx_model, data)
    R = data.site_xmat[site_id].reshape(3, 3)
    p = data.site_xpos[site_id]
    top = jnp.concatenate([R, p[:, None]], axis=1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], top.dtype)], axis=0)


def make_forward_kinematics(backend: str = "dh", path: str | Path | None = None):
    """A pure function q (6,) -> T_world_camera (4, 4) for ``backend`` "dh" or "mjx"."""
    check_choice("backend", backend, BACKENDS)
    if backend == "dh":
        return kinematics.forward_kinematics
    import mujoco

    model, mx = _cached(str(Path(ASSET if path is None else path).resolve()))
    site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, CAMERA_SITE)
    return jax.tree_util.Partial(mjx_forward_kinematics, mx, site_id)

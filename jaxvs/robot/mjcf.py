"""Build the MJCF model of the RV-2AJ + gantry from the DH table (the asset's source).

``python -m jaxvs.robot.mjcf`` rewrites ``assets/rv2aj_gantry.xml``. Each DH
link becomes a body whose frame is the DH frame before its joint rotation
(``Tz(d) Tx(a) Rx(alpha)`` of the previous link, then ``Rz(theta_offset)``),
with a hinge about its local z, so MuJoCo's kinematics equal the DH chain.
The camera is a site ``camera_optical`` (OpenCV axes: +z optical axis, y
down) and a MuJoCo camera ``eye`` (which looks along its -z with y up, i.e.
the same frame turned 180 deg about x), at the paper camera's vertical field
of view. The target is a mocap body with the markers as sites and, for
rendering, as discs of `MARKER_DISC_RADIUS` on a dark plate, each disc
its own saturated colour (`MARKER_COLORS`, in marker order) so an
image identifies every marker without tracking (``jaxvs.vision``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import camera as camera_mod
from . import rv2aj

ASSET = Path(__file__).resolve().parent / "assets" / "rv2aj_gantry.xml"

#: Plausible link masses [kg] (the RV-2AJ arm weighs about 17 kg).
LINK_MASSES = (5.0, 4.0, 2.5, 1.0, 0.5)
CARRIAGE_MASS = 8.0
#: Distance of the gantry rail beside the robot base, along world -x [m] (drawn only).
RAIL_OFFSET = 0.3
CAMERA_MASS = 0.1
#: Radius of a rendered marker disc [m].
MARKER_DISC_RADIUS = 0.006
#: Half thickness of a rendered marker disc [m] (a printed dot: 0.1 mm).
MARKER_DISC_HALF_THICKNESS = 0.00005
#: RGB of the rendered marker discs, in marker order: red, green, blue,
#: yellow, cyan, magenta (at most 6 markers can be rendered).
MARKER_COLORS = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0, 0.0), (0.0, 1.0, 1.0), (1.0, 0.0, 1.0))


def _rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _trans(x, y, z):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _quat(R) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z), MuJoCo order."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=np.float64).reshape(-1))
    return q


def _fmt(v) -> str:
    return " ".join(f"{x:.12g}" for x in np.asarray(v, dtype=float).ravel())


def _pose_attrs(T) -> str:
    return f'pos="{_fmt(T[:3, 3])}" quat="{_fmt(_quat(T[:3, :3]))}"'


def fovy_degrees(camera=None) -> float:
    """MuJoCo's vertical field of view for a pinhole camera: 2 atan(h / (2 |fy|)) [deg]."""
    camera = camera_mod.paper_camera() if camera is None else camera
    return math.degrees(2.0 * math.atan(camera.height / (2.0 * abs(float(camera.fy)))))


#: The asset name of a textured target's image (``build_mjcf(texture=...)``;
#: pass its PNG bytes as ``MjModel.from_xml_string(xml, {TEXTURE_ASSET: png})``).
TEXTURE_ASSET = "target_texture.png"


def _texture_assets(hx: float, hy: float) -> list[str]:
    """A quad mesh of half size (hx, hy) in z = 0 facing -z (the camera side),
    its texture coordinates the image's (u right = +x, v down = +y)."""
    hx, hy = float(hx), float(hy)
    if not (hx > 0 and hy > 0 and math.isfinite(hx) and math.isfinite(hy)):
        raise ValueError(f"texture: half sizes must be positive and finite, got {(hx, hy)}")
    return [
        f'    <texture name="target_print" type="2d" file="{TEXTURE_ASSET}"/>',
        # Emissive, matte: the print's grey levels do not depend on the light.
        '    <material name="target_print" texture="target_print" rgba="1 1 1 1" emission="1" specular="0" shininess="0"/>',
        f'    <mesh name="target_print" vertex="{-hx:.9g} {-hy:.9g} 0 {hx:.9g} {-hy:.9g} 0 {hx:.9g} {hy:.9g} 0 {-hx:.9g} {hy:.9g} 0" '
        'texcoord="0 0 1 0 1 1 0 1" face="0 2 1 0 3 2" inertia="shell"/>',
    ]


def build_mjcf(target_points=None, camera=None, *, texture=None) -> str:
    """The MJCF text of the robot, its camera and a mocap target with marker sites.

    ``texture``: None (coloured marker discs at ``target_points``) or the half
    size (hx, hy) [m] of a printed target: a quad in the marker plane z = 0
    textured with the image asset `TEXTURE_ASSET` (its right and down
    the target's +x and +y), and no discs (an ArUco marker, a calibration board)."""
    pts = np.asarray(camera_mod.default_target() if target_points is None else target_points, dtype=float)
    max_points = len(MARKER_COLORS) if texture is None else 10_000
    if pts.ndim != 2 or pts.shape[1] != 3 or not 1 <= pts.shape[0] <= max_points:
        raise ValueError(f"target_points must have shape (n, 3) with 1 <= n <= {len(MARKER_COLORS)} (one colour per marker), got {pts.shape}")
    # Markers and plate: emissive / matte, no specular highlight (a highlight
    # would whiten part of a disc and bias its centroid).
    marker_materials = [
        f'    <material name="marker{k}" rgba="{_fmt(MARKER_COLORS[k])} 1" emission="1" specular="0" shininess="0"/>'
        for k in range(pts.shape[0] if texture is None else 0)
    ]
    lines = [
        '<mujoco model="rv2aj_gantry">',
        "  <!-- Generated by `python -m jaxvs.robot.mjcf` from jaxvs/robot/rv2aj.py; do not edit by hand. -->",
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option timestep="0.0333333333333" gravity="0 0 -9.81"/>',
        "  <visual><global offwidth=\"640\" offheight=\"480\"/></visual>",
        "  <asset>",
        '    <material name="link" rgba="0.85 0.85 0.8 1"/>',
        '    <material name="joint" rgba="0.25 0.3 0.35 1"/>',
        # The plate: dark behind colour discs; white behind a print (the paper
        # around a marker: ArUco needs a light quiet zone, and a dark plate at
        # the print's edge merges with the marker's border when seen obliquely).
        '    <material name="plate" rgba="0.05 0.05 0.05 1" specular="0" shininess="0"/>' if texture is None else
        '    <material name="plate" rgba="0.95 0.95 0.95 1" emission="1" specular="0" shininess="0"/>',
        *(marker_materials if texture is None else []),
        *([] if texture is None else _texture_assets(*texture)),
        "  </asset>",
        "  <worldbody>",
        '    <light pos="0.3 0 1.5" dir="0 0 -1" directional="true"/>',
        f'    <geom name="floor" type="plane" pos="0 0 {rv2aj.TABLE_HEIGHT - 0.75:.6g}" size="2 2 0.01" rgba="0.5 0.5 0.5 1" contype="0" conaffinity="0"/>',
        # No table top is drawn at TABLE_HEIGHT: the pixel-noise calibration
        # renders the target up to 60 cm below the camera, through it.
        # The gantry rail along GANTRY_AXIS (world y), beside the robot
        # (RAIL_OFFSET along world -x; the carriage reaches over with a
        # bracket): at HOME the arm reaches along the gantry, and the table
        # in front of it is never under the rail.
        f'    <geom name="rail" type="box" pos="{-RAIL_OFFSET:.6g} 0 -0.02" size="0.06 {rv2aj.GANTRY_TRAVEL + 0.1} 0.02" material="joint" contype="0" conaffinity="0"/>',
        '    <body name="carriage" pos="0 0 0">',
        f'      <joint name="gantry" type="slide" axis="{_fmt(rv2aj.GANTRY_AXIS)}" range="{-rv2aj.GANTRY_TRAVEL} {rv2aj.GANTRY_TRAVEL}"/>',
        f'      <geom type="box" size="0.1 0.1 0.02" mass="{CARRIAGE_MASS}" material="joint" contype="0" conaffinity="0"/>',
        f'      <geom name="bracket" type="box" pos="{-RAIL_OFFSET / 2:.6g} 0 -0.02" size="{RAIL_OFFSET / 2:.6g} 0.05 0.015" mass="0" material="joint" contype="0" conaffinity="0"/>',
    ]
    indent = "      "
    T_prev_fixed = np.eye(4)  # fixed part of the previous link (identity at the base)
    for i in range(5):
        T_body = T_prev_fixed @ _rz(rv2aj.DH_THETA_OFFSET[i])
        lo, hi = rv2aj.LOWER_LIMITS[i + 1], rv2aj.UPPER_LIMITS[i + 1]
        d, a = rv2aj.DH_D[i], rv2aj.DH_A[i]
        lines.append(f'{indent}<body name="link{i + 1}" {_pose_attrs(T_body)}>')
        lines.append(f'{indent}  <joint name="J{i + 1}" type="hinge" axis="0 0 1" range="{lo:.12g} {hi:.12g}"/>')
        if abs(a) + abs(d) > 1e-9:
            lines.append(
                f'{indent}  <geom type="capsule" fromto="0 0 0 {a:.12g} 0 {d:.12g}" size="0.035" mass="{LINK_MASSES[i]}" material="link" contype="0" conaffinity="0"/>'
            )
        else:
            lines.append(f'{indent}  <geom type="sphere" size="0.04" mass="{LINK_MASSES[i]}" material="joint" contype="0" conaffinity="0"/>')
        T_prev_fixed = _trans(0, 0, d) @ _trans(a, 0, 0) @ _rx(rv2aj.DH_ALPHA[i])
        indent += "  "
    T_flange = T_prev_fixed
    T_cam = T_flange @ rv2aj.T_FLANGE_CAMERA
    T_eye = T_cam @ _rx(math.pi)
    lines += [
        f'{indent}<site name="flange" {_pose_attrs(T_flange)} size="0.005"/>',
        f'{indent}<site name="camera_optical" {_pose_attrs(T_cam)} size="0.005"/>',
        f'{indent}<geom type="box" {_pose_attrs(T_cam)} size="0.02 0.02 0.015" mass="{CAMERA_MASS}" material="joint" contype="0" conaffinity="0"/>',
        f'{indent}<camera name="eye" {_pose_attrs(T_eye)} fovy="{fovy_degrees(camera):.12g}"/>',
    ]
    for i in reversed(range(5)):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines.append("    </body>")
    half = float(np.max(np.abs(pts[:, :2]))) + 0.02 if texture is None else max(float(v) for v in texture) + 0.01
    # Default target pose: 28 cm straight ahead of the camera at HOME, facing it.
    T_home = _trans(*(rv2aj.HOME[0] * rv2aj.GANTRY_AXIS))
    for i in range(5):
        T_home = T_home @ _rz(rv2aj.HOME[i + 1] + rv2aj.DH_THETA_OFFSET[i]) @ _trans(0, 0, rv2aj.DH_D[i]) @ _trans(rv2aj.DH_A[i], 0, 0) @ _rx(rv2aj.DH_ALPHA[i])
    T_target = T_home @ rv2aj.T_FLANGE_CAMERA @ _trans(0, 0, 0.28)
    lines.append(f'    <body name="target" mocap="true" {_pose_attrs(T_target)}>')
    lines.append(f'      <geom name="plate" type="box" pos="0 0 0.002" size="{half:.6g} {half:.6g} 0.001" material="plate" contype="0" conaffinity="0"/>')
    # The camera looks at the target's -z side: each disc's front face lies in
    # the marker plane z = 0, the plate behind it. Discs are thin: the side
    # wall of a 1 mm disc, seen obliquely, pulls the centroid towards the
    # principal point (0.2-0.5 px at 640 x 480, like a 0.5 mm depth error).
    if texture is not None:
        lines.append('      <geom name="target_print" type="mesh" mesh="target_print" material="target_print" contype="0" conaffinity="0"/>')
        lines += ["    </body>", "  </worldbody>", "</mujoco>", ""]
        return "\n".join(lines)
    for k, p in enumerate(pts):
        lines.append(f'      <site name="marker{k}" pos="{_fmt(p)}" size="0.006"/>')
        lines.append(
            f'      <geom name="marker{k}_disc" type="cylinder" pos="{_fmt(p + np.array([0, 0, MARKER_DISC_HALF_THICKNESS]))}" size="{MARKER_DISC_RADIUS:g} {MARKER_DISC_HALF_THICKNESS:g}" material="marker{k}" contype="0" conaffinity="0"/>'
        )
    lines += ["    </body>", "  </worldbody>", "</mujoco>", ""]
    return "\n".join(lines)


def write_asset(path: Path = ASSET) -> Path:
    """Write the MJCF asset atomically."""
    from ..files import atomic_write_text

    return atomic_write_text(path, build_mjcf())


def chain_mjcf(robot) -> str:
    """An MJCF of ``robot``'s (a [`jaxvs.robot.Robot`][jaxvs.robot.description.Robot]) kinematic chain:
    bodies, joints with the limits, the camera site ``robot.camera_site`` and
    a "home" keyframe, equal to its DH chain. As in [`build_mjcf`][jaxvs.robot.mjcf.build_mjcf], each
    revolute body's frame is the previous joint's fixed part then
    Rz(theta_offset), with a hinge about its local z; a prismatic joint is a
    slide along its axis."""
    lines = [f'<mujoco model="{robot.name}">',
             "  <!-- Generated by jaxvs.robot.mjcf.write_mjcf from the robot's DH description. -->",
             '  <compiler angle="radian" autolimits="true"/>', "  <worldbody>"]
    indent = "    "
    T_prev = np.eye(4)
    for i, (name, kind) in enumerate(zip(robot.joint_names, robot.joint_types)):
        d, a, alpha, offset = robot.dh[i]
        lo, hi = robot.lower[i], robot.upper[i]
        if kind == "prismatic":
            lines.append(f'{indent}<body name="link{i}" {_pose_attrs(T_prev)}>')
            lines.append(f'{indent}  <joint name="{name}" type="slide" axis="{_fmt(robot.axes[i])}" range="{lo:.15g} {hi:.15g}"/>')
            T_prev = np.eye(4)
        else:
            lines.append(f'{indent}<body name="link{i}" {_pose_attrs(T_prev @ _rz(offset))}>')
            lines.append(f'{indent}  <joint name="{name}" type="hinge" axis="0 0 1" range="{lo:.15g} {hi:.15g}"/>')
            T_prev = _trans(0, 0, d) @ _trans(a, 0, 0) @ _rx(alpha)
        lines.append(f'{indent}  <geom type="sphere" size="0.03" mass="1" contype="0" conaffinity="0"/>')
        indent += "  "
    lines.append(f'{indent}<site name="{robot.camera_site}" {_pose_attrs(T_prev @ np.asarray(robot.flange_camera))} size="0.005"/>')
    for _ in robot.joint_names:
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += ["  </worldbody>", f'  <keyframe><key name="home" qpos="{_fmt(robot.home)}"/></keyframe>', "</mujoco>", ""]
    return "\n".join(lines)


def write_mjcf(robot, path=None) -> Path:
    """Write [`chain_mjcf`][jaxvs.robot.mjcf.chain_mjcf] (robot) atomically to ``path`` (default ``robot.mjcf``)."""
    from ..files import atomic_write_text

    return atomic_write_text(Path(path if path is not None else robot.mjcf), chain_mjcf(robot))


if __name__ == "__main__":  # pragma: no cover
    print("wrote", write_asset())

"""The Mitsubishi RV-2AJ (5 DOF) on a 1-DOF linear gantry, with an eye-in-hand camera.

Joint vector q (6,): ``[gantry (m), J1, J2, J3, J4, J5 (rad)]``.

* Gantry: a prismatic axis along the world y axis carrying the robot base;
  travel +-0.5 m, speed 0.5 m/s (our choice; the paper does not give one).
  The base frame is the world frame shifted by q[0] along y. At HOME the
  waist J1 turns the arm's reach along the gantry (J1 = 90 deg; the rail is
  drawn beside the robot, ``mjcf.RAIL_OFFSET``), so the
  carriage and the pitch joints J2-J4 share the motion along the reach and
  the height: the one redundant degree of freedom, which the IK's null
  space spends on keeping the joints away from their limits
  (``kinematics.IKConfig``).
* Arm: standard DH (Craig's "distal" form, T_i = Rz(theta_i) Tz(d_i)
  Tx(a_i) Rx(alpha_i)), from the RV-2AJ manual as given in DESIGN.md:
  J1 d = 300 mm, alpha = -90 deg; J2 theta - 90 deg, a = 250 mm;
  J3 a = 160 mm; J4 theta + 90 deg, alpha = +90 deg; J5 d = 72 mm.
  J2, J3, J4 are parallel (pitch); J5 rolls about the tool axis; the arm
  has no wrist yaw, so orientation about one axis comes only from J1.
* Camera: on the flange, its optical axis (+z, OpenCV convention: x right,
  y down) along the tool axis z5, 40 mm beyond the flange, x / y aligned
  with x5 / y5 (see ``T_FLANGE_CAMERA`` for why). At HOME it looks straight
  down (optical axis along world -z) at a target lying on the table, as in
  the paper: A (about the optical axis) is the wrist roll J5 (the waist J1
  makes the sideways motion, camera y, and J5 takes back the turn it gives
  the camera), B (about camera y) the pitch of J2-J4, and the rotation about
  camera x (horizontal, along the arm's reach) is the one the 5-DOF arm
  cannot make.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "DH_D",
    "DH_A",
    "DH_ALPHA",
    "DH_THETA_OFFSET",
    "JOINT_NAMES",
    "LOWER_LIMITS",
    "UPPER_LIMITS",
    "SPEED_LIMITS",
    "GANTRY_TRAVEL",
    "GANTRY_SPEED",
    "GANTRY_AXIS",
    "CAMERA_OFFSET",
    "T_FLANGE_CAMERA",
    "HOME",
    "TABLE_HEIGHT",
    "N_JOINTS",
]

N_JOINTS = 6
JOINT_NAMES = ("gantry", "J1", "J2", "J3", "J4", "J5")

# Standard DH of the 5 arm joints [m, rad].
DH_D = np.array([0.300, 0.0, 0.0, 0.0, 0.072])
DH_A = np.array([0.0, 0.250, 0.160, 0.0, 0.0])
DH_ALPHA = np.deg2rad([-90.0, 0.0, 0.0, 90.0, 0.0])
DH_THETA_OFFSET = np.deg2rad([0.0, -90.0, 0.0, 90.0, 0.0])

GANTRY_TRAVEL = 0.5  # [m], symmetric
GANTRY_SPEED = 0.5  # [m/s]
#: Direction of the gantry's travel in the world frame (along the reach at HOME).
GANTRY_AXIS = np.array([0.0, 1.0, 0.0])

#: Joint limits: gantry [m], then J1..J5 [rad].
LOWER_LIMITS = np.concatenate([[-GANTRY_TRAVEL], np.deg2rad([-150.0, -60.0, -110.0, -90.0, -200.0])])
UPPER_LIMITS = np.concatenate([[GANTRY_TRAVEL], np.deg2rad([150.0, 120.0, 120.0, 90.0, 200.0])])
#: Joint speed limits: gantry [m/s], then J1..J5 [rad/s].
SPEED_LIMITS = np.concatenate([[GANTRY_SPEED], np.deg2rad([180.0, 90.0, 135.0, 180.0, 210.0])])

#: Camera origin along the tool axis beyond the flange [m].
CAMERA_OFFSET = 0.04
#: Flange -> camera: 40 mm along z5, axes aligned with x5 / y5. With J5 at 0
#: the camera y axis is then the axis the arm pitches about (J2, J3, J4), so
#: the paper's B (about camera y) is the pitch; at HOME the camera x axis is
#: horizontal along the reach (world -x), and rotation about it needs a wrist
#: yaw the arm does not have: the axis left out of the 5 task axes. (With
#: J5 turned away from 0 the pitch axis is no longer camera y; the IK spends
#: its one redundant degree, waist + wrist roll + carriage, on turning J5
#: back, see ``kinematics.IKConfig``.)
T_FLANGE_CAMERA = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, CAMERA_OFFSET], [0.0, 0.0, 0.0, 1.0]]
)

#: Home: the waist turned so the arm reaches along the gantry (J1 = 90 deg),
#: the carriage 14 cm back, the camera at (0, 0.215, 0.100) m looking
#: straight down (J2 = 83, J3 = 55, J4 = 42 deg: the pitch joints sum to
#: 180 deg so the tool axis points along world -z), a target lying 28 cm
#: below it (Exp. I) on a table at z = -0.180 m. With the reach along the
#: gantry the carriage and the pitch joints share the motion along the reach
#: (the one redundant degree); this HOME is where the IK's null space comes
#: to rest (its joint-limit barrier at its least along the self-motion, to
#: 0.05 deg/s), so the arm starts still. Across the gantry (J1 = 0) the
#: pitch joints alone fix x, z and B and the small arm (links 250 / 160 mm,
#: J3 <= 120 deg, |J4| <= 90 deg) keeps at best about 8 deg of margin over
#: Exp. I and II (``python benchmarks/home_search.py --j1 0``). This HOME
#: keeps >= 20 deg on every joint over Exp. I and II in the closed loop
#: (``python -m benchmarks.joint_margins``; tests/test_joint_margins.py).
HOME = np.concatenate([[-0.14], np.deg2rad([90.0, 83.0, 55.0, 42.0, 0.0])])
#: Height of the table the target lies on at HOME [m] (world z).
TABLE_HEIGHT = -0.180

"""The Mitsubishi RV-2AJ (5 DOF) on a 1-DOF linear gantry, with an eye-in-hand camera.

Joint vector q (6,): ``[gantry (m), J1, J2, J3, J4, J5 (rad)]``.

* Gantry: a prismatic axis along the world x axis carrying the robot base;
  travel +-0.5 m, speed 0.5 m/s (our choice; the paper does not give one).
  The base frame is the world frame shifted by q[0] along x.
* Arm: standard DH (Craig's "distal" form, T_i = Rz(theta_i) Tz(d_i)
  Tx(a_i) Rx(alpha_i)), from the RV-2AJ manual as given in DESIGN.md:
  J1 d = 300 mm, alpha = -90 deg; J2 theta - 90 deg, a = 250 mm;
  J3 a = 160 mm; J4 theta + 90 deg, alpha = +90 deg; J5 d = 72 mm.
  J2, J3, J4 are parallel (pitch); J5 rolls about the tool axis; the arm
  has no wrist yaw, so orientation about one axis comes only from J1.
* Camera: on the flange, its optical axis (+z, OpenCV convention: x right,
  y down) along the tool axis z5, 40 mm beyond the flange, x / y aligned
  with x5 / y5 (see ``T_FLANGE_CAMERA`` for why).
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
    "CAMERA_OFFSET",
    "T_FLANGE_CAMERA",
    "HOME",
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

#: Joint limits: gantry [m], then J1..J5 [rad].
LOWER_LIMITS = np.concatenate([[-GANTRY_TRAVEL], np.deg2rad([-150.0, -60.0, -110.0, -90.0, -200.0])])
UPPER_LIMITS = np.concatenate([[GANTRY_TRAVEL], np.deg2rad([150.0, 120.0, 120.0, 90.0, 200.0])])
#: Joint speed limits: gantry [m/s], then J1..J5 [rad/s].
SPEED_LIMITS = np.concatenate([[GANTRY_SPEED], np.deg2rad([180.0, 90.0, 135.0, 180.0, 210.0])])

#: Camera origin along the tool axis beyond the flange [m].
CAMERA_OFFSET = 0.04
#: Flange -> camera: 40 mm along z5, axes aligned with x5 / y5. At HOME the
#: camera y axis is then horizontal (world +y), the axis the arm pitches
#: about (J2, J3, J4), so the paper's B (about y) is reachable; the camera x
#: axis is vertical (world -z): yaw about it comes only from J1, which also
#: moves the camera sideways, so it is the axis left out of the 5 task axes.
#: (Rotating the camera 90 deg on the flange to make the image "upright"
#: would make B and the lateral translation both depend on J1 alone, and the
#: task Jacobian singular at HOME.)
T_FLANGE_CAMERA = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, CAMERA_OFFSET], [0.0, 0.0, 0.0, 1.0]]
)

#: Home: gantry centred, arm reaching forward with the camera at
#: (0.397, 0, 0.517) m looking horizontally along world +x (J2 = 30, J3 = 60, J4 = 0 deg:
#: the pitch joints sum to 90 deg so the tool axis is horizontal); every joint
#: is inside its limits with margin, and a target 28 cm ahead (Exp. I) is in view.
HOME = np.concatenate([[0.0], np.deg2rad([0.0, 30.0, 60.0, 0.0, 0.0])])

"""Robots as data (the RV-2AJ + gantry, a UR5e), their kinematics and IK, MJCF assets and the MJX backend."""

from . import kinematics as kinematics
from . import rv2aj as rv2aj
from . import description as description
from .description import RV2AJ as RV2AJ, UR5E as UR5E, Robot as Robot
from .kinematics import (
    IKConfig as IKConfig,
    IKInfo as IKInfo,
    UNCONTROLLED_ROW as UNCONTROLLED_ROW,
    camera_jacobian as camera_jacobian,
    camera_pose as camera_pose,
    check_joints as check_joints,
    forward_kinematics as forward_kinematics,
    geometric_jacobian as geometric_jacobian,
    ik_step as ik_step,
    task_jacobian as task_jacobian,
)

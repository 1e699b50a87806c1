"""The robot: LocoHarv-3's model, kinematics and limits, and the seams every layer shares.

The seams: the :class:`Robot` backend protocol and its :class:`ExecutionReport`
(``robot.interface``), :class:`JointTrajectory` (``robot.trajectory``) and the sensor values
(``robot.sensors``). ``sim/`` and ``drivers/`` implement them and import only this layer.
"""

from locoharv.robot.arms import ARMS, arm_chain, arm_joints
from locoharv.robot.export import export_mjcf, export_urdf
from locoharv.robot.info import describe_twin
from locoharv.robot.interface import ExecutionReport, Robot
from locoharv.robot.kinematics import SerialChain, left_arm_chain, right_arm_chain, spot_arm_chain
from locoharv.robot.model import add_robot, robot_spec
from locoharv.robot.sensors import LidarScan, PinholeIntrinsics, RgbdFrame
from locoharv.robot.spec import LOCOHARV3, HarvesterSpec
from locoharv.robot.spot_ik import spot_arm_ik
from locoharv.robot.trajectory import JointTrajectory, time_parameterize

__all__ = [
    "ARMS",
    "LOCOHARV3",
    "ExecutionReport",
    "HarvesterSpec",
    "JointTrajectory",
    "LidarScan",
    "PinholeIntrinsics",
    "RgbdFrame",
    "Robot",
    "SerialChain",
    "add_robot",
    "arm_chain",
    "arm_joints",
    "describe_twin",
    "export_mjcf",
    "export_urdf",
    "left_arm_chain",
    "right_arm_chain",
    "robot_spec",
    "spot_arm_chain",
    "spot_arm_ik",
    "time_parameterize",
]

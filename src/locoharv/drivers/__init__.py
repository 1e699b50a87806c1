"""Hardware drivers behind the Robot interface: Spot, the LX-16A servo bus, the RealSense."""

from locoharv.drivers.hardware import HardwareRobot, RobotConfig, load_robot_config
from locoharv.drivers.lx16a_bus import (
    CommandLimitError,
    DualArmServos,
    Lx16aBus,
    ServoBusConfig,
    ServoCalibration,
    load_servo_config,
)
from locoharv.drivers.lx16a_emulator import Lx16aEmulator, VirtualServo, serve
from locoharv.drivers.lx16a_protocol import Command, Lx16aProtocolError, Packet, PacketParser
from locoharv.drivers.realsense import RealSenseCamera, RealSenseConfig
from locoharv.drivers.spot import SpotConfig, SpotConnectionError, SpotDriver

__all__ = [
    "Command",
    "CommandLimitError",
    "DualArmServos",
    "HardwareRobot",
    "Lx16aBus",
    "Lx16aEmulator",
    "Lx16aProtocolError",
    "Packet",
    "PacketParser",
    "RealSenseCamera",
    "RealSenseConfig",
    "RobotConfig",
    "ServoBusConfig",
    "ServoCalibration",
    "SpotConfig",
    "SpotConnectionError",
    "SpotDriver",
    "VirtualServo",
    "load_robot_config",
    "load_servo_config",
    "serve",
]

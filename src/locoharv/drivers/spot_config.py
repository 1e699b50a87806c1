"""How to reach Spot and how a session with it fails: :class:`SpotConfig` (the robot config's
``spot:`` section) and the driver's errors."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Literal

from locoharv.errors import ConfigError, LocoHarvError, UnknownNameError

__all__ = ["ESTOP_LEVELS", "SpotCommandError", "SpotConfig", "SpotConnectionError"]

# What SpotDriver.estop() asserts (bosdyn.api.EstopStopLevel): sit then cut, or cut at once.
ESTOP_LEVELS = ("settle_then_cut", "cut")


class SpotConnectionError(LocoHarvError):
    """The robot did not answer (network, robot rebooted, service stopped)."""


class SpotCommandError(LocoHarvError):
    """The robot refused a command (lease, power, E-Stop, invalid command).

    Attributes:
        kind: what was refused, for callers to branch on: ``lease_claimed`` (another client
            holds the body lease), ``estop_config`` (no E-Stop configuration to join, or a
            replacement refused while powered), ``read_only``, ``refused`` (anything else).
    """

    def __init__(self, message: str, kind: str = "refused") -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class SpotConfig:
    """How to reach Spot.

    Attributes:
        hostname: robot address (``192.168.80.3`` on Spot's own WiFi, ``10.0.0.3`` on the
            payload port; ``127.0.0.1`` for ``locoharv emulate``).
        port: the robot's gRPC port (443 on a robot).
        username: robot account.
        password_env: environment variable holding the password (never in the file).
        password: the password itself, for the emulator's fixed account only.
        ca_cert: root certificate to trust; None: Boston Dynamics' (shipped with bosdyn-client).
        rpc_timeout_s: timeout of every RPC [s].
        estop_timeout_s: the E-Stop endpoint's timeout: without a check-in for this long the
            robot settles and cuts its motors [s].
        take_lease: take the body lease even when another client (the tablet) holds it;
            False: acquire it, and fail when it is held.
        replace_estop_config: replace the robot's E-Stop configuration with one holding only
            this endpoint (the tablet's E-Stop stops working); refused while the motors are on.
            False: join the active configuration as one more endpoint.
        estop_level: what :meth:`SpotDriver.estop` asserts: ``settle_then_cut`` (the robot
            sits, then cuts motor power) or ``cut`` (motor power off at once; the robot drops).
        power_on: power the motors on at connect.
        stand: stand up at connect (the arm only moves on a standing robot).
        hand_color_source, hand_depth_source: image sources of the hand camera.
        client_name: name of this client in the robot's logs and lease owner.
    """

    hostname: str = "192.168.80.3"
    port: int = 443
    username: str = "user"
    password_env: str = "BOSDYN_CLIENT_PASSWORD"
    password: str | None = None
    ca_cert: str | None = None
    rpc_timeout_s: float = 2.0
    estop_timeout_s: float = 5.0
    take_lease: bool = False
    replace_estop_config: bool = False
    estop_level: Literal["settle_then_cut", "cut"] = "settle_then_cut"
    power_on: bool = True
    stand: bool = True
    hand_color_source: str = "hand_color_image"
    hand_depth_source: str = "hand_depth_in_hand_color_frame"
    client_name: str = "locoharv"

    def __post_init__(self) -> None:
        if not 0 < self.port < 65536:
            raise ValueError(f"port {self.port} outside 1-65535")
        for name in ("rpc_timeout_s", "estop_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 [s], got {getattr(self, name)}")
        if self.estop_level not in ESTOP_LEVELS:
            raise UnknownNameError("spot.estop_level", self.estop_level, ESTOP_LEVELS)

    def resolve_password(self) -> str:
        """The password: ``password`` if set, else the ``password_env`` variable.

        Raises:
            ConfigError: neither is set.
        """
        if self.password is not None:
            return self.password
        value = os.environ.get(self.password_env)
        if value is None:
            raise ConfigError(
                f"spot: no password; set the environment variable {self.password_env} "
                "(or spot.password for the emulator)"
            )
        return value

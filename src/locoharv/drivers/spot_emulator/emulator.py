"""A local Spot: the subset of Spot's gRPC services the driver uses, on 127.0.0.1 over TLS.

The services are bosdyn-api's own service definitions (``bosdyn.api.*_service_pb2_grpc``), so
``bosdyn-client`` talks to this server exactly as it talks to a robot; only the address, the
port and the root certificate differ. Implemented: auth, robot-id, directory, time-sync, lease,
estop, power, robot-state, robot-command and image. Every response carries a header with
``CODE_OK``; every service but auth and robot-id requires the token auth handed out.

The emulated robot:

- the arm follows ``ArmJointMoveCommand`` trajectories (linear between the knots, in robot
  time; reference time and knot times as sent);
- the base integrates an ``SE2VelocityCommand`` in its body frame until the command's end time,
  then stops (as Spot does: a velocity command carries its own deadline);
- a full-body stop freezes both where they are; a safe power off sits, then powers off;
- the body lease: ``acquire`` fails with ``RESOURCE_ALREADY_CLAIMED`` while another client (the
  tablet, :meth:`SpotEmulator.add_other_client`) holds it; ``take`` pre-empts the holder, whose
  lease is then older than the active one;
- the software E-Stop as Boston Dynamics documents it (docs/concepts/estop_service.md): a
  configuration (one ``PDB_rooted`` slot at boot) that endpoints register against, several
  per role; every endpoint's first check-in has no valid challenge and changes nothing; the
  motors power on only while every endpoint checks in at NONE; an endpoint that asserts CUT
  or SETTLE_THEN_CUT, or misses its check-in for its timeout, cuts the motors (everything
  stops; motion commands answer ``STATUS_NOT_POWERED_ON`` until powered on again); setting a
  new configuration forgets every registered endpoint and cuts the motors; deregistering with
  the motors on is refused;
- ``robot.events`` records power and posture changes in order (``power_on``, ``stand``,
  ``sit``, ``power_off``, ``cut``) so tests can check how the robot was stopped;
- the hand camera returns a synthetic colour image and a depth image in the colour frame
  (``hand_depth_in_hand_color_frame``), with pinhole intrinsics and the sensor's pose.

The TLS certificate is made at start (a throw-away CA and a server certificate for
``*.spot.robot``, the authorities bosdyn-client asks for) and written to ``cert_dir``; the
client loads ``ca_path`` instead of Boston Dynamics' root.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from concurrent import futures
from pathlib import Path
from typing import Any

import grpc
import numpy as np
from numpy.typing import NDArray

from locoharv.drivers.spot_emulator.robot_services import add_robot_services
from locoharv.drivers.spot_emulator.session_services import AuthInterceptor, add_session_services
from locoharv.drivers.spot_emulator.state import EmulatedSpot, ServiceState
from locoharv.drivers.spot_emulator.tls import make_tls_files

__all__ = ["SpotEmulator"]

log = logging.getLogger(__name__)


class SpotEmulator:
    """The local Spot service on ``host:port`` (TLS; module docstring).

    Args:
        cert_dir: where the CA and server certificates are written (``ca_path``).
        host: address to listen on (loopback only by design).
        port: TCP port; 0 picks a free one (``port`` has it after ``start``).
        username, password: the one account auth accepts.
        clock: robot clock [s] (wall time: bosdyn-client time-syncs against it).
    """

    def __init__(
        self,
        cert_dir: str | Path,
        host: str = "127.0.0.1",
        port: int = 0,
        username: str = "user",
        password: str = "password",
        clock: Any = time.time,
    ) -> None:
        self.cert_dir = Path(cert_dir)
        self.host = host
        self.port = port
        self.username = username
        self.password = password
        self.services = ServiceState(username, password, clock)
        self.ca_path = self.cert_dir / "spot-ca.pem"
        self._server: grpc.Server | None = None
        self._closed = threading.Event()
        self._supervisor: threading.Thread | None = None

    def _supervise(self) -> None:
        # The robot keeps its E-Stop timeout whether or not anyone can reach it.
        while not self._closed.wait(0.05):
            with self.services.lock:
                self.services.now()

    @property
    def robot(self) -> EmulatedSpot:
        """The emulated robot's state (take ``services.lock`` for consistent reads)."""
        return self.services.robot

    @property
    def address(self) -> str:
        """``host:port``."""
        return f"{self.host}:{self.port}"

    def start(self) -> SpotEmulator:
        """Start serving (makes the certificates on first start)."""
        if not (self.cert_dir / "spot-server.key").exists():
            make_tls_files(self.cert_dir)
        key = (self.cert_dir / "spot-server.key").read_bytes()
        cert = (self.cert_dir / "spot-server.pem").read_bytes()
        s = self.services
        server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=8), interceptors=[AuthInterceptor(s)]
        )
        add_session_services(server, s)
        add_robot_services(server, s)
        creds = grpc.ssl_server_credentials([(key, cert)])
        bound = server.add_secure_port(f"{self.host}:{self.port}", creds)
        if bound == 0:
            raise OSError(f"Spot emulator: cannot listen on {self.host}:{self.port}")
        self.port = bound
        server.start()
        self._server = server
        if self._supervisor is None:
            self._supervisor = threading.Thread(
                target=self._supervise, name="spot-emulator-estop", daemon=True
            )
            self._supervisor.start()
        log.info("Spot emulator on %s (CA %s)", self.address, self.ca_path)
        return self

    def stop(self, grace_s: float = 0.0) -> None:
        """Stop serving: the connection drops, the robot lives on (its E-Stop timeout still
        cuts the motors); ``start`` serves again on the same port."""
        if self._server is not None:
            self._server.stop(grace_s).wait()
            self._server = None

    def close(self) -> None:
        """Stop serving and end the robot's supervision thread."""
        self.stop()
        self._closed.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=1.0)
            self._supervisor = None

    def restart(self) -> None:
        """A robot reboot: stop, forget tokens, the lease and the E-Stop endpoints (the
        configuration stays), and serve again."""
        self.stop()
        s = self.services
        with s.lock:
            s.tokens.clear()
            s.lease = None
            s.lease_epoch = secrets.token_hex(8)
            s.estop_endpoints.clear()
            s.robot.halt(s.clock())
            s.robot.motors_on = s.robot.standing = False
            s.now()
        self.start()

    def add_other_client(
        self,
        name: str = "tablet",
        lease: bool = True,
        estop: bool = True,
        powered: bool = False,
        estop_timeout_s: float | None = None,
    ) -> Any:
        """Another client on the robot (``ServiceState.add_other_client``); its lease."""
        with self.services.lock:
            return self.services.add_other_client(name, lease, estop, powered, estop_timeout_s)

    def drop_other_client(self, name: str = "tablet") -> None:
        """The other client's E-Stop endpoint stops checking in."""
        with self.services.lock:
            self.services.drop_other_client(name)

    def __enter__(self) -> SpotEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def arm_q(self) -> NDArray[np.float64]:
        """The emulated arm's joints now [rad] (in ``spot_constants.ARM_JOINT_NAMES`` order)."""
        with self.services.lock:
            return self.services.robot.arm_at(self.services.now())

    def body_xyyaw(self) -> NDArray[np.float64]:
        """The emulated base in odom now: x, y [m], yaw [rad]."""
        with self.services.lock:
            self.services.robot.advance_base(self.services.now())
            return self.services.robot.base_xyyaw.copy()

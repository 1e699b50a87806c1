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
- a full-body stop freezes both where they are;
- the software E-Stop: once an endpoint is registered, a check-in must arrive within its timeout,
  or the robot cuts motor power (everything stops; motion commands answer
  ``STATUS_NOT_POWERED_ON`` until the motors are powered on again). That is what stops the robot
  when the client disappears;
- the hand camera returns a synthetic colour image and a depth image in the colour frame
  (``hand_depth_in_hand_color_frame``), with pinhole intrinsics and the sensor's pose.

The TLS certificate is made at start (a throw-away CA and a server certificate for
``*.spot.robot``, the authorities bosdyn-client asks for) and written to ``cert_dir``; the
client loads ``ca_path`` instead of Boston Dynamics' root.
"""

from __future__ import annotations

import datetime
import ipaddress
import logging
import math
import secrets
import threading
import time
from concurrent import futures
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
import numpy as np
from bosdyn.api import (
    auth_pb2,
    auth_service_pb2_grpc,
    basic_command_pb2,
    directory_pb2,
    directory_service_pb2_grpc,
    estop_pb2,
    estop_service_pb2_grpc,
    header_pb2,
    image_pb2,
    image_service_pb2_grpc,
    lease_pb2,
    lease_service_pb2_grpc,
    power_pb2,
    power_service_pb2_grpc,
    robot_command_pb2,
    robot_command_service_pb2_grpc,
    robot_id_pb2,
    robot_id_service_pb2_grpc,
    robot_state_pb2,
    robot_state_service_pb2_grpc,
    time_sync_pb2,
    time_sync_service_pb2_grpc,
)
from bosdyn.api.arm_command_pb2 import ArmJointMoveCommand
from numpy.typing import NDArray

from locoharv.robot.arms import arm_chain
from locoharv.robot.spot_constants import STANDING_HEIGHT_M
from locoharv.robot.transforms import inverse, pose, rot_z

__all__ = ["SpotEmulator", "make_tls_files"]

log = logging.getLogger(__name__)

# bosdyn-client's bootstrap authorities and the one the directory hands out for every service.
AUTHORITY = "api.spot.robot"
_TLS_NAMES = ("*.spot.robot", "api.spot.robot", "auth.spot.robot", "id.spot.robot")
# Service name -> gRPC service type, as a robot's directory lists them.
SERVICES = {
    "auth": "bosdyn.api.AuthService",
    "robot-id": "bosdyn.api.RobotIdService",
    "directory": "bosdyn.api.DirectoryService",
    "time-sync": "bosdyn.api.TimeSyncService",
    "lease": "bosdyn.api.LeaseService",
    "estop": "bosdyn.api.EstopService",
    "power": "bosdyn.api.PowerService",
    "robot-state": "bosdyn.api.RobotStateService",
    "robot-command": "bosdyn.api.RobotCommandService",
    "image": "bosdyn.api.ImageService",
}
_OPEN_SERVICES = ("bosdyn.api.AuthService", "bosdyn.api.RobotIdService")
CLOCK_ID = "locoharv-spot-emulator"
# Spot reports its arm joints under these names (robot-state joint_states).
SPOT_ARM_STATE_NAMES = ("arm0.sh0", "arm0.sh1", "arm0.el0", "arm0.el1", "arm0.wr0", "arm0.wr1")
# The hand camera: image size [px], focal length [px] and the depth scale [counts per m].
HAND_CAMERA_SIZE = (640, 480)
HAND_CAMERA_FOCAL_PX = 552.0
HAND_DEPTH_SCALE = 1000.0
HAND_COLOR_SOURCE = "hand_color_image"
HAND_DEPTH_SOURCE = "hand_depth_in_hand_color_frame"
HAND_SENSOR_FRAME = "hand_color_image_sensor"
# The emulated scene in front of the hand camera: a plane this far away [m].
_SCENE_DEPTH_M = 0.8
# Arm pose at start-up: Spot's stowed arm [rad].
STOWED_ARM_Q = (0.0, -3.1, 3.1, 0.0, 0.0, 0.0)
# A reply's round trip on loopback, reported by time sync [s].
_ROUND_TRIP_S = 1e-4


def make_tls_files(directory: Path) -> tuple[Path, Path, Path]:
    """A throw-away CA and a server certificate for ``*.spot.robot`` and 127.0.0.1.

    Returns:
        Paths of the CA certificate (what the client trusts), the server certificate and the
        server's private key (PEM).
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    directory.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    lifetime = datetime.timedelta(days=30)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(name("LocoHarv Spot emulator CA"))
        .issuer_name(name("LocoHarv Spot emulator CA"))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + lifetime)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    alt = [x509.DNSName(n) for n in _TLS_NAMES] + [
        x509.IPAddress(ipaddress.ip_address("127.0.0.1"))
    ]
    cert = (
        x509.CertificateBuilder()
        .subject_name(name(AUTHORITY))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + lifetime)
        .add_extension(x509.SubjectAlternativeName(alt), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    ca_path = directory / "spot-ca.pem"
    cert_path = directory / "spot-server.pem"
    key_path = directory / "spot-server.key"
    ca_path.write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    key_path.chmod(0o600)
    return ca_path, cert_path, key_path


def _stamp(ts: Any, t: float) -> None:
    ts.seconds = math.floor(t)
    ts.nanos = int((t - math.floor(t)) * 1e9)


def _seconds(ts: Any) -> float:
    return float(ts.seconds) + ts.nanos * 1e-9


def _duration(d: Any) -> float:
    return float(d.seconds) + d.nanos * 1e-9


def _set_pose(pose: Any, X: NDArray[np.float64]) -> None:
    """Fill a geometry_pb2.SE3Pose from a 4x4 transform."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(X[:3, :3]).as_quat()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in X[:3, 3])
    pose.rotation.w, pose.rotation.x, pose.rotation.y, pose.rotation.z = w, x, y, z


@dataclass
class _ArmMotion:
    """A joint trajectory in robot time: knot times (n,) [s] and positions (n, 6) [rad]."""

    times: NDArray[np.float64]
    positions: NDArray[np.float64]

    def at(self, t: float) -> NDArray[np.float64]:
        return np.array([np.interp(t, self.times, self.positions[:, j]) for j in range(6)])


@dataclass
class EmulatedSpot:
    """State of the emulated robot (all times robot time [s], wall clock here).

    Attributes:
        arm_q: arm joints when the current motion started (or now, with no motion) [rad].
        base_xyyaw: base pose in odom at ``base_time``: x, y [m], yaw [rad].
        base_velocity: body-frame velocity vx, vy [m/s], wz [rad/s] until ``velocity_until``.
        motors_on: motor power.
        estopped: the E-Stop cut (a missed check-in, or an endpoint asking for a stop).
        commands: every accepted RobotCommand, in order (tests read it).
    """

    arm_q: NDArray[np.float64] = field(default_factory=lambda: np.array(STOWED_ARM_Q))
    arm_motion: _ArmMotion | None = None
    base_xyyaw: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    base_time: float = field(default_factory=time.time)
    base_velocity: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    velocity_until: float = 0.0
    motors_on: bool = False
    estopped: bool = False
    commands: list[robot_command_pb2.RobotCommand] = field(default_factory=list)

    def arm_at(self, t: float) -> NDArray[np.float64]:
        return self.arm_q.copy() if self.arm_motion is None else self.arm_motion.at(t)

    def advance_base(self, t: float) -> None:
        """Integrate the base velocity up to ``t`` (exact for piecewise-constant commands)."""
        end = min(t, self.velocity_until)
        dt = end - self.base_time
        if dt > 0 and np.any(self.base_velocity != 0.0):
            vx, vy, wz = self.base_velocity
            x, y, yaw = self.base_xyyaw
            steps = max(1, math.ceil(dt / 0.01))
            h = dt / steps
            for _ in range(steps):
                x += h * (vx * math.cos(yaw) - vy * math.sin(yaw))
                y += h * (vx * math.sin(yaw) + vy * math.cos(yaw))
                yaw += h * wz
            self.base_xyyaw = np.array([x, y, yaw])
        self.base_time = t
        if t >= self.velocity_until:
            self.base_velocity = np.zeros(3)

    def halt(self, t: float) -> None:
        """Stop everything where it is at ``t``."""
        self.arm_q = self.arm_at(t)
        self.arm_motion = None
        self.advance_base(t)
        self.base_velocity = np.zeros(3)
        self.velocity_until = t

    def X_odom_body(self, t: float) -> NDArray[np.float64]:
        self.advance_base(t)
        x, y, yaw = self.base_xyyaw
        # odom sits on the ground; the body stands above it
        return pose(rot_z(yaw), (x, y, STANDING_HEIGHT_M))


class _Services:
    """All the servicers, over one shared robot state (one lock)."""

    def __init__(self, username: str, password: str, clock: Any) -> None:
        self.username = username
        self.password = password
        self.clock = clock
        self.lock = threading.RLock()
        self.robot = EmulatedSpot(base_time=clock())
        self.tokens: set[str] = set()
        self.lease: lease_pb2.Lease | None = None
        self.lease_owner = lease_pb2.LeaseOwner()
        self.estop_config = estop_pb2.EstopConfig(unique_id="0")
        self.estop_endpoint: estop_pb2.EstopEndpoint | None = None
        self.estop_last_checkin = 0.0
        self.estop_challenge = 0
        self.rpc_counts: dict[str, int] = {}
        self._command_id = 0
        self._command_end: dict[int, float] = {}
        self.commands_by_id: dict[int, robot_command_pb2.RobotCommand] = {}
        self.last_arm_command_id = 0
        self._power_id = 0

    # ------------------------------------------------------------------ helpers
    def header(self, request: Any, response: Any, received: float) -> Any:
        response.header.request_header.CopyFrom(request.header)
        _stamp(response.header.request_received_timestamp, received)
        _stamp(response.header.response_timestamp, self.clock())
        response.header.error.code = header_pb2.CommonError.CODE_OK
        return response

    def now(self) -> float:
        """Robot time, after applying the E-Stop's timeout."""
        t = self.clock()
        ep = self.estop_endpoint
        if ep is not None and not self.robot.estopped:
            timeout = _duration(ep.timeout)
            if t - self.estop_last_checkin > timeout:
                log.warning("Spot emulator: E-Stop check-in missed for %.1f s: cutting", timeout)
                self.cut(t)
        return t

    def cut(self, t: float) -> None:
        self.robot.halt(t)
        self.robot.estopped = True
        self.robot.motors_on = False

    def lease_ok(self, lease: lease_pb2.Lease) -> lease_pb2.LeaseUseResult:
        result = lease_pb2.LeaseUseResult(attempted_lease=lease)
        if self.lease is None or lease.epoch != self.lease.epoch or lease.resource != "body":
            result.status = lease_pb2.LeaseUseResult.STATUS_INVALID_LEASE
        else:
            result.status = lease_pb2.LeaseUseResult.STATUS_OK
            result.owner.CopyFrom(self.lease_owner)
            result.latest_known_lease.CopyFrom(lease)
        return result


class _Auth(auth_service_pb2_grpc.AuthServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def GetAuthToken(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = auth_pb2.GetAuthTokenResponse()
        if request.username == self.s.username and request.password == self.s.password:
            token = secrets.token_hex(16)
            with self.s.lock:
                self.s.tokens.add(token)
            r.status, r.token = auth_pb2.GetAuthTokenResponse.STATUS_OK, token
        else:
            r.status = auth_pb2.GetAuthTokenResponse.STATUS_INVALID_LOGIN
        return self.s.header(request, r, t)


class _RobotId(robot_id_service_pb2_grpc.RobotIdServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def GetRobotId(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = robot_id_pb2.RobotIdResponse()
        r.robot_id.serial_number = "locoharv-emulator"
        r.robot_id.species = "spot"
        r.robot_id.nickname = "emulated-spot"
        r.robot_id.software_release.version.major_version = 5
        r.robot_id.software_release.version.minor_version = 2
        return self.s.header(request, r, t)


class _Directory(directory_service_pb2_grpc.DirectoryServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def _entry(self, name: str) -> directory_pb2.ServiceEntry:
        return directory_pb2.ServiceEntry(
            name=name, type=SERVICES[name], authority=AUTHORITY, user_token_required=True
        )

    def ListServiceEntries(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = directory_pb2.ListServiceEntriesResponse()
        r.service_entries.extend(self._entry(n) for n in SERVICES)
        return self.s.header(request, r, t)

    def GetServiceEntry(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = directory_pb2.GetServiceEntryResponse()
        if request.service_name in SERVICES:
            r.status = directory_pb2.GetServiceEntryResponse.STATUS_OK
            r.service_entry.CopyFrom(self._entry(request.service_name))
        else:
            r.status = directory_pb2.GetServiceEntryResponse.STATUS_NONEXISTENT_SERVICE
        return self.s.header(request, r, t)


class _TimeSync(time_sync_service_pb2_grpc.TimeSyncServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def TimeSyncUpdate(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = time_sync_pb2.TimeSyncUpdateResponse(clock_identifier=CLOCK_ID)
        r.state.status = time_sync_pb2.TimeSyncState.STATUS_OK
        # Same machine, same clock: no skew.
        r.state.best_estimate.clock_skew.seconds = 0
        r.state.best_estimate.round_trip_time.nanos = int(_ROUND_TRIP_S * 1e9)
        _stamp(r.state.measurement_time, t)
        return self.s.header(request, r, t)


class _Lease(lease_service_pb2_grpc.LeaseServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def _grant(self, request: Any) -> lease_pb2.Lease:
        s = self.s
        epoch = secrets.token_hex(8)
        s.lease = lease_pb2.Lease(resource="body", epoch=epoch, sequence=[1])
        s.lease_owner = lease_pb2.LeaseOwner(client_name=request.header.client_name)
        return s.lease

    def TakeLease(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = lease_pb2.TakeLeaseResponse()
        with self.s.lock:
            if request.resource != "body":
                r.status = lease_pb2.TakeLeaseResponse.STATUS_INVALID_RESOURCE
            else:
                r.status = lease_pb2.TakeLeaseResponse.STATUS_OK
                r.lease.CopyFrom(self._grant(request))
                r.lease_owner.CopyFrom(self.s.lease_owner)
        return self.s.header(request, r, t)

    def AcquireLease(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = lease_pb2.AcquireLeaseResponse()
        with self.s.lock:
            if request.resource != "body":
                r.status = lease_pb2.AcquireLeaseResponse.STATUS_INVALID_RESOURCE
            elif self.s.lease is not None:
                r.status = lease_pb2.AcquireLeaseResponse.STATUS_RESOURCE_ALREADY_CLAIMED
                r.lease_owner.CopyFrom(self.s.lease_owner)
            else:
                r.status = lease_pb2.AcquireLeaseResponse.STATUS_OK
                r.lease.CopyFrom(self._grant(request))
                r.lease_owner.CopyFrom(self.s.lease_owner)
        return self.s.header(request, r, t)

    def ReturnLease(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = lease_pb2.ReturnLeaseResponse()
        with self.s.lock:
            if self.s.lease is not None and request.lease.epoch == self.s.lease.epoch:
                self.s.lease = None
                r.status = lease_pb2.ReturnLeaseResponse.STATUS_OK
            else:
                r.status = lease_pb2.ReturnLeaseResponse.STATUS_NOT_ACTIVE_LEASE
        return self.s.header(request, r, t)

    def RetainLease(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        with self.s.lock:
            r = lease_pb2.RetainLeaseResponse(lease_use_result=self.s.lease_ok(request.lease))
        return self.s.header(request, r, t)

    def ListLeases(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = lease_pb2.ListLeasesResponse()
        with self.s.lock:
            res = r.resources.add(resource="body")
            if self.s.lease is not None:
                res.lease.CopyFrom(self.s.lease)
                res.lease_owner.CopyFrom(self.s.lease_owner)
        return self.s.header(request, r, t)


class _Estop(estop_service_pb2_grpc.EstopServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def GetEstopConfig(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        with self.s.lock:
            r = estop_pb2.GetEstopConfigResponse(active_config=self.s.estop_config)
        return self.s.header(request, r, t)

    def SetEstopConfig(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = estop_pb2.SetEstopConfigResponse()
        with self.s.lock:
            if request.target_config_id != self.s.estop_config.unique_id:
                r.status = estop_pb2.SetEstopConfigResponse.STATUS_INVALID_ID
            else:
                config = estop_pb2.EstopConfig()
                config.CopyFrom(request.config)
                config.unique_id = str(int(self.s.estop_config.unique_id) + 1)
                for i, ep in enumerate(config.endpoints):
                    ep.unique_id = f"endpoint-{config.unique_id}-{i}"
                self.s.estop_config = config
                r.status = estop_pb2.SetEstopConfigResponse.STATUS_SUCCESS
                r.active_config.CopyFrom(config)
        return self.s.header(request, r, t)

    def RegisterEstopEndpoint(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = estop_pb2.RegisterEstopEndpointResponse()
        with self.s.lock:
            if request.target_config_id != self.s.estop_config.unique_id:
                r.status = estop_pb2.RegisterEstopEndpointResponse.STATUS_CONFIG_MISMATCH
            else:
                ep = estop_pb2.EstopEndpoint()
                ep.CopyFrom(request.new_endpoint)
                if not ep.unique_id:
                    ep.unique_id = request.target_endpoint.unique_id or "endpoint"
                self.s.estop_endpoint = ep
                self.s.estop_last_checkin = t
                r.status = estop_pb2.RegisterEstopEndpointResponse.STATUS_SUCCESS
                r.new_endpoint.CopyFrom(ep)
        return self.s.header(request, r, t)

    def DeregisterEstopEndpoint(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = estop_pb2.DeregisterEstopEndpointResponse()
        with self.s.lock:
            self.s.estop_endpoint = None
            r.status = estop_pb2.DeregisterEstopEndpointResponse.STATUS_SUCCESS
        return self.s.header(request, r, t)

    def EstopCheckIn(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = estop_pb2.EstopCheckInResponse()
        with self.s.lock:
            s = self.s
            s.now()
            ep = s.estop_endpoint
            if ep is None or request.endpoint.unique_id != ep.unique_id:
                r.status = estop_pb2.EstopCheckInResponse.STATUS_ENDPOINT_UNKNOWN
            elif s.estop_challenge and request.response != (
                ~s.estop_challenge & 0xFFFFFFFFFFFFFFFF
            ):
                r.status = estop_pb2.EstopCheckInResponse.STATUS_INCORRECT_CHALLENGE_RESPONSE
            else:
                r.status = estop_pb2.EstopCheckInResponse.STATUS_OK
                s.estop_last_checkin = t
                if request.stop_level != estop_pb2.ESTOP_LEVEL_NONE:
                    s.cut(t)
                elif s.robot.estopped:
                    s.robot.estopped = False  # released: motors stay off until powered on
            s.estop_challenge = secrets.randbits(63)
            r.challenge = s.estop_challenge
        return self.s.header(request, r, t)

    def GetEstopSystemStatus(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = estop_pb2.GetEstopSystemStatusResponse()
        with self.s.lock:
            self.s.now()
            r.status.stop_level = (
                estop_pb2.ESTOP_LEVEL_CUT if self.s.robot.estopped else estop_pb2.ESTOP_LEVEL_NONE
            )
        return self.s.header(request, r, t)


class _Power(power_service_pb2_grpc.PowerServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def PowerCommand(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = power_pb2.PowerCommandResponse()
        with self.s.lock:
            s = self.s
            s.now()
            r.lease_use_result.CopyFrom(s.lease_ok(request.lease))
            if r.lease_use_result.status != lease_pb2.LeaseUseResult.STATUS_OK:
                r.status = power_pb2.STATUS_UNKNOWN
            elif request.request == power_pb2.PowerCommandRequest.REQUEST_ON_MOTORS:
                if s.robot.estopped:
                    r.status = power_pb2.STATUS_ESTOPPED
                else:
                    s.robot.motors_on = True
                    r.status = power_pb2.STATUS_SUCCESS
            elif request.request == power_pb2.PowerCommandRequest.REQUEST_OFF_MOTORS:
                s.robot.halt(t)
                s.robot.motors_on = False
                r.status = power_pb2.STATUS_SUCCESS
            else:
                r.status = power_pb2.STATUS_INTERNAL_ERROR
            s._power_id += 1
            r.power_command_id = s._power_id
        return self.s.header(request, r, t)

    def PowerCommandFeedback(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = power_pb2.PowerCommandFeedbackResponse(status=power_pb2.STATUS_SUCCESS)
        return self.s.header(request, r, t)


class _RobotState(robot_state_service_pb2_grpc.RobotStateServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def GetRobotState(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = robot_state_pb2.RobotStateResponse()
        with self.s.lock:
            s = self.s
            s.now()
            robot = s.robot
            st = r.robot_state
            st.power_state.motor_power_state = (
                robot_state_pb2.PowerState.MOTOR_POWER_STATE_ON
                if robot.motors_on
                else robot_state_pb2.PowerState.MOTOR_POWER_STATE_OFF
            )
            es = st.estop_states.add(
                name="software_estop", type=robot_state_pb2.EStopState.TYPE_SOFTWARE
            )
            es.state = (
                robot_state_pb2.EStopState.STATE_ESTOPPED
                if robot.estopped
                else robot_state_pb2.EStopState.STATE_NOT_ESTOPPED
            )
            ks = st.kinematic_state
            _stamp(ks.acquisition_timestamp, t)
            q = robot.arm_at(t)
            dq = (robot.arm_at(t + 1e-3) - q) / 1e-3
            for name, qi, vi in zip(SPOT_ARM_STATE_NAMES, q, dq):
                js = ks.joint_states.add(name=name)
                js.position.value, js.velocity.value = float(qi), float(vi)
            _fill_body_snapshot(ks.transforms_snapshot, robot.X_odom_body(t), q)
        return self.s.header(request, r, t)

    def GetRobotHardwareConfiguration(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = robot_state_pb2.RobotHardwareConfigurationResponse()
        r.hardware_configuration.can_power_command_request_off_robot = False
        return self.s.header(request, r, t)


def _fill_body_snapshot(
    snapshot: Any, X_odom_body: NDArray[np.float64], q: NDArray[np.float64]
) -> None:
    """Spot's frame tree: ``body`` is the root; ``odom``, ``vision`` and ``hand`` hang off it."""
    snapshot.child_to_parent_edge_map["body"].parent_frame_name = ""
    X_body_odom = inverse(X_odom_body)
    for frame in ("odom", "vision"):
        edge = snapshot.child_to_parent_edge_map[frame]
        edge.parent_frame_name = "body"
        _set_pose(edge.parent_tform_child, X_body_odom)
    edge = snapshot.child_to_parent_edge_map["hand"]
    edge.parent_frame_name = "body"
    _set_pose(edge.parent_tform_child, arm_chain("spot_arm").fk(q))


class _RobotCommand(robot_command_service_pb2_grpc.RobotCommandServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    def RobotCommand(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        R = robot_command_pb2.RobotCommandResponse
        r = R()
        with self.s.lock:
            s = self.s
            s.now()
            r.lease_use_result.CopyFrom(s.lease_ok(request.lease))
            command = request.command
            if r.lease_use_result.status != lease_pb2.LeaseUseResult.STATUS_OK:
                r.status, r.message = R.STATUS_UNKNOWN, "no valid lease"
                return s.header(request, r, t)
            if command.full_body_command.HasField("stop_request"):
                s.robot.halt(t)
                r.status = R.STATUS_OK
                return self._accept(request, r, t, t)
            if not s.robot.motors_on:
                r.status, r.message = R.STATUS_NOT_POWERED_ON, "motors are off"
                return s.header(request, r, t)
            sync = command.synchronized_command
            end = t
            if sync.HasField("arm_command"):
                if not sync.arm_command.HasField("arm_joint_move_command"):
                    r.status, r.message = R.STATUS_UNSUPPORTED, "only ArmJointMoveCommand"
                    return s.header(request, r, t)
                end = max(end, self._arm(sync.arm_command.arm_joint_move_command.trajectory, t))
            if sync.HasField("mobility_command"):
                mobility = sync.mobility_command
                if mobility.HasField("se2_velocity_request"):
                    v = mobility.se2_velocity_request
                    s.robot.advance_base(t)
                    s.robot.base_velocity = np.array(
                        [v.velocity.linear.x, v.velocity.linear.y, v.velocity.angular]
                    )
                    s.robot.velocity_until = _seconds(v.end_time)
                    end = max(end, s.robot.velocity_until)
                elif not (mobility.HasField("stand_request") or mobility.HasField("stop_request")):
                    r.status, r.message = R.STATUS_UNSUPPORTED, "mobility: velocity, stand, stop"
                    return s.header(request, r, t)
                elif mobility.HasField("stop_request"):
                    s.robot.advance_base(t)
                    s.robot.base_velocity = np.zeros(3)
            r.status = R.STATUS_OK
            return self._accept(request, r, t, end)

    def _arm(self, trajectory: Any, t: float) -> float:
        robot = self.s.robot
        ref = _seconds(trajectory.reference_time) if trajectory.HasField("reference_time") else t
        start_q = robot.arm_at(t)
        times, rows = [t], [start_q]
        for point in trajectory.points:
            tk = ref + _duration(point.time_since_reference)
            q = rows[-1].copy()
            for j, name in enumerate(("sh0", "sh1", "el0", "el1", "wr0", "wr1")):
                if point.position.HasField(name):
                    q[j] = getattr(point.position, name).value
            if tk <= times[-1]:  # a knot in the past: the arm starts from where it is
                rows[-1] = q if tk < t else rows[-1]
                continue
            times.append(tk)
            rows.append(q)
        robot.arm_q = start_q
        robot.arm_motion = _ArmMotion(np.array(times), np.array(rows))
        return times[-1]

    def _accept(self, request: Any, r: Any, t: float, end: float) -> Any:
        s = self.s
        s._command_id += 1
        r.robot_command_id = s._command_id
        s._command_end[s._command_id] = end
        s.robot.commands.append(request.command)
        s.commands_by_id[s._command_id] = request.command
        if request.command.synchronized_command.HasField("arm_command"):
            s.last_arm_command_id = s._command_id
        return s.header(request, r, t)

    def RobotCommandFeedback(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = robot_command_pb2.RobotCommandFeedbackResponse()
        processing = basic_command_pb2.RobotCommandFeedbackStatus.STATUS_PROCESSING
        with self.s.lock:
            s = self.s
            end = s._command_end.get(request.robot_command_id)
            command = s.commands_by_id.get(request.robot_command_id)
            if end is None or command is None:
                return self._invalid(request, r, t)
            if command.full_body_command.HasField("stop_request"):
                r.feedback.full_body_feedback.status = processing
                r.feedback.full_body_feedback.stop_feedback.SetInParent()
                return s.header(request, r, t)
            sync_fb = r.feedback.synchronized_feedback
            sync = command.synchronized_command
            if sync.HasField("mobility_command"):
                sync_fb.mobility_command_feedback.status = processing
                if sync.mobility_command.HasField("stand_request"):
                    sync_fb.mobility_command_feedback.stand_feedback.status = (
                        basic_command_pb2.StandCommand.Feedback.STATUS_IS_STANDING
                    )
            if sync.HasField("arm_command"):
                arm_fb = sync_fb.arm_command_feedback
                arm_fb.status = processing
                arm = arm_fb.arm_joint_move_feedback
                if request.robot_command_id != s.last_arm_command_id:
                    arm_fb.status = (
                        basic_command_pb2.RobotCommandFeedbackStatus.STATUS_COMMAND_OVERRIDDEN
                    )
                    arm.status = ArmJointMoveCommand.Feedback.STATUS_COMPLETE
                elif s.now() >= end or s.robot.arm_motion is None:
                    arm.status = ArmJointMoveCommand.Feedback.STATUS_COMPLETE
                else:
                    arm.status = ArmJointMoveCommand.Feedback.STATUS_IN_PROGRESS
                    left = max(0.0, end - t)
                    arm.time_to_goal.seconds = int(left)
                    arm.time_to_goal.nanos = int((left - int(left)) * 1e9)
        return self.s.header(request, r, t)

    def _invalid(self, request: Any, r: Any, t: float) -> Any:
        self.s.header(request, r, t)
        r.header.error.code = header_pb2.CommonError.CODE_INVALID_REQUEST
        r.header.error.message = f"unknown robot_command_id {request.robot_command_id}"
        return r


class _Image(image_service_pb2_grpc.ImageServiceServicer):
    def __init__(self, s: _Services) -> None:
        self.s = s

    @staticmethod
    def _source(name: str) -> image_pb2.ImageSource:
        w, h = HAND_CAMERA_SIZE
        src = image_pb2.ImageSource(name=name, cols=w, rows=h, depth_scale=HAND_DEPTH_SCALE)
        src.pinhole.intrinsics.focal_length.x = HAND_CAMERA_FOCAL_PX
        src.pinhole.intrinsics.focal_length.y = HAND_CAMERA_FOCAL_PX
        src.pinhole.intrinsics.principal_point.x = (w - 1) / 2
        src.pinhole.intrinsics.principal_point.y = (h - 1) / 2
        src.image_type = (
            image_pb2.ImageSource.IMAGE_TYPE_DEPTH
            if name == HAND_DEPTH_SOURCE
            else image_pb2.ImageSource.IMAGE_TYPE_VISUAL
        )
        return src

    def ListImageSources(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = image_pb2.ListImageSourcesResponse()
        r.image_sources.extend(self._source(n) for n in (HAND_COLOR_SOURCE, HAND_DEPTH_SOURCE))
        return self.s.header(request, r, t)

    def GetImage(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = image_pb2.GetImageResponse()
        w, h = HAND_CAMERA_SIZE
        with self.s.lock:
            q = self.s.robot.arm_at(t)
            X_odom_body = self.s.robot.X_odom_body(t)
        for req in request.image_requests:
            resp = r.image_responses.add()
            if req.image_source_name not in (HAND_COLOR_SOURCE, HAND_DEPTH_SOURCE):
                resp.status = image_pb2.ImageResponse.STATUS_UNKNOWN_CAMERA
                continue
            resp.status = image_pb2.ImageResponse.STATUS_OK
            resp.source.CopyFrom(self._source(req.image_source_name))
            shot = resp.shot
            _stamp(shot.acquisition_time, t)
            shot.frame_name_image_sensor = HAND_SENSOR_FRAME
            _fill_body_snapshot(shot.transforms_snapshot, X_odom_body, q)
            edge = shot.transforms_snapshot.child_to_parent_edge_map[HAND_SENSOR_FRAME]
            edge.parent_frame_name = "hand"
            # Optical frame (x right, y down, z forward) looking along the hand's +x.
            X_hand_sensor = np.eye(4)
            X_hand_sensor[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
            X_hand_sensor[:3, 3] = (0.02, 0.0, 0.03)
            _set_pose(edge.parent_tform_child, X_hand_sensor)
            image = shot.image
            image.cols, image.rows = w, h
            image.format = image_pb2.Image.FORMAT_RAW
            if req.image_source_name == HAND_COLOR_SOURCE:
                u = np.linspace(0, 255, w, dtype=np.float64)
                rgb = np.zeros((h, w, 3), dtype=np.uint8)
                rgb[..., 0] = u[None, :].astype(np.uint8)
                rgb[..., 1] = 140
                rgb[..., 2] = np.linspace(0, 255, h, dtype=np.float64)[:, None].astype(np.uint8)
                image.pixel_format = image_pb2.Image.PIXEL_FORMAT_RGB_U8
                image.data = rgb.tobytes()
            else:
                depth = np.full((h, w), round(_SCENE_DEPTH_M * HAND_DEPTH_SCALE), dtype="<u2")
                image.pixel_format = image_pb2.Image.PIXEL_FORMAT_DEPTH_U16
                image.data = depth.tobytes()
        return self.s.header(request, r, t)


class _AuthInterceptor(grpc.ServerInterceptor):
    """Every service but auth and robot-id needs ``authorization: Bearer <token>``."""

    def __init__(self, s: _Services) -> None:
        self.s = s

    def intercept_service(self, continuation: Any, details: Any) -> Any:
        service = details.method.split("/")[1] if "/" in details.method else ""
        with self.s.lock:
            self.s.rpc_counts[details.method] = self.s.rpc_counts.get(details.method, 0) + 1
        if service in _OPEN_SERVICES:
            return continuation(details)
        metadata = dict(details.invocation_metadata)
        token = str(metadata.get("authorization", "")).removeprefix("Bearer ")
        with self.s.lock:
            ok = token in self.s.tokens
        if ok:
            return continuation(details)

        def deny(request: Any, context: Any) -> Any:
            context.abort(grpc.StatusCode.UNAUTHENTICATED, "invalid or missing user token")

        return grpc.unary_unary_rpc_method_handler(deny)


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
        self.services = _Services(username, password, clock)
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
            futures.ThreadPoolExecutor(max_workers=8), interceptors=[_AuthInterceptor(s)]
        )
        auth_service_pb2_grpc.add_AuthServiceServicer_to_server(_Auth(s), server)
        robot_id_service_pb2_grpc.add_RobotIdServiceServicer_to_server(_RobotId(s), server)
        directory_service_pb2_grpc.add_DirectoryServiceServicer_to_server(_Directory(s), server)
        time_sync_service_pb2_grpc.add_TimeSyncServiceServicer_to_server(_TimeSync(s), server)
        lease_service_pb2_grpc.add_LeaseServiceServicer_to_server(_Lease(s), server)
        estop_service_pb2_grpc.add_EstopServiceServicer_to_server(_Estop(s), server)
        power_service_pb2_grpc.add_PowerServiceServicer_to_server(_Power(s), server)
        robot_state_service_pb2_grpc.add_RobotStateServiceServicer_to_server(_RobotState(s), server)
        robot_command_service_pb2_grpc.add_RobotCommandServiceServicer_to_server(
            _RobotCommand(s), server
        )
        image_service_pb2_grpc.add_ImageServiceServicer_to_server(_Image(s), server)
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
        """A robot reboot: stop, forget tokens, leases and the E-Stop, and serve again."""
        self.stop()
        s = self.services
        with s.lock:
            s.tokens.clear()
            s.lease = None
            s.estop_endpoint = None
            s.robot.halt(s.clock())
            s.robot.motors_on = False
            s.robot.estopped = False
        self.start()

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

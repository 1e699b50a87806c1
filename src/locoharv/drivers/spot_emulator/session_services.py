"""The local Spot's session services: auth, robot-id, directory, time-sync, lease, E-Stop and
power, and the interceptor that asks every other service for the token auth handed out."""

from __future__ import annotations

import logging
import secrets
from typing import Any

import grpc
from bosdyn.api import (
    auth_pb2,
    auth_service_pb2_grpc,
    directory_pb2,
    directory_service_pb2_grpc,
    estop_pb2,
    estop_service_pb2_grpc,
    lease_pb2,
    lease_service_pb2_grpc,
    power_pb2,
    power_service_pb2_grpc,
    robot_id_pb2,
    robot_id_service_pb2_grpc,
    time_sync_pb2,
    time_sync_service_pb2_grpc,
)

from locoharv.drivers.spot_emulator.state import (
    DEFAULT_ESTOP_ROLE,
    PDB_ROOTED_MAX_TIMEOUT_S,
    ServiceState,
    seconds_of,
    stamp,
)
from locoharv.drivers.spot_emulator.tls import AUTHORITY

__all__ = ["CLOCK_ID", "SERVICES", "AuthInterceptor", "add_session_services"]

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
log = logging.getLogger(__name__)

_OPEN_SERVICES = ("bosdyn.api.AuthService", "bosdyn.api.RobotIdService")
CLOCK_ID = "locoharv-spot-emulator"
# A reply's round trip on loopback, reported by time sync [s].
_ROUND_TRIP_S = 1e-4


class _Auth(auth_service_pb2_grpc.AuthServiceServicer):
    def __init__(self, s: ServiceState) -> None:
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
    def __init__(self, s: ServiceState) -> None:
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
    def __init__(self, s: ServiceState) -> None:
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
    def __init__(self, s: ServiceState) -> None:
        self.s = s

    def TimeSyncUpdate(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = time_sync_pb2.TimeSyncUpdateResponse(clock_identifier=CLOCK_ID)
        r.state.status = time_sync_pb2.TimeSyncState.STATUS_OK
        # Same machine, same clock: no skew.
        r.state.best_estimate.clock_skew.seconds = 0
        r.state.best_estimate.round_trip_time.nanos = int(_ROUND_TRIP_S * 1e9)
        stamp(r.state.measurement_time, t)
        return self.s.header(request, r, t)


class _Lease(lease_service_pb2_grpc.LeaseServiceServicer):
    """The body lease: acquire only when unclaimed, take pre-empts the holder (its lease is
    then older than the active one, and its commands answer ``STATUS_OLDER``)."""

    def __init__(self, s: ServiceState) -> None:
        self.s = s

    def TakeLease(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = lease_pb2.TakeLeaseResponse()
        with self.s.lock:
            if request.resource != "body":
                r.status = lease_pb2.TakeLeaseResponse.STATUS_INVALID_RESOURCE
            else:
                previous = self.s.lease_owner.client_name if self.s.lease is not None else ""
                r.status = lease_pb2.TakeLeaseResponse.STATUS_OK
                r.lease.CopyFrom(self.s.grant_lease(request.header.client_name))
                r.lease_owner.CopyFrom(self.s.lease_owner)
                if previous:
                    log.warning("Spot emulator: lease taken from %s", previous)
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
                r.lease.CopyFrom(self.s.grant_lease(request.header.client_name))
                r.lease_owner.CopyFrom(self.s.lease_owner)
        return self.s.header(request, r, t)

    def ReturnLease(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = lease_pb2.ReturnLeaseResponse()
        with self.s.lock:
            active = self.s.lease
            if (
                active is not None
                and request.lease.epoch == active.epoch
                and list(request.lease.sequence[:1]) == list(active.sequence)
            ):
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
    """The software E-Stop (docs/concepts/estop_service.md): a configuration of endpoint slots,
    endpoints registered against it (several may share a role), challenge-response check-ins.

    Setting a configuration forgets every registered endpoint and cuts the motors; a check-in
    with a wrong challenge response (every endpoint's first) changes nothing but hands out the
    next challenge; deregistering with the motors on is refused (``STATUS_MOTORS_ON``).
    """

    def __init__(self, s: ServiceState) -> None:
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
                self.s.replace_estop_config(config, t)
                r.status = estop_pb2.SetEstopConfigResponse.STATUS_SUCCESS
                r.active_config.CopyFrom(self.s.estop_config)
        return self.s.header(request, r, t)

    def RegisterEstopEndpoint(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        R = estop_pb2.RegisterEstopEndpointResponse
        r = R()
        with self.s.lock:
            s = self.s
            roles = {e.role for e in s.estop_config.endpoints}
            new = request.new_endpoint
            timeout = seconds_of(new.timeout)
            target = request.target_endpoint.unique_id
            if request.target_config_id != s.estop_config.unique_id:
                r.status = R.STATUS_CONFIG_MISMATCH
            elif request.target_endpoint.role not in roles or (
                target and target not in s.estop_endpoints
            ):
                r.status = R.STATUS_ENDPOINT_MISMATCH
            elif timeout <= 0 or (
                new.role == DEFAULT_ESTOP_ROLE and timeout > PDB_ROOTED_MAX_TIMEOUT_S
            ):
                r.status = R.STATUS_INVALID_ENDPOINT
            else:
                if target:
                    del s.estop_endpoints[target]  # replacing an active endpoint
                r.status = R.STATUS_SUCCESS
                r.new_endpoint.CopyFrom(s.register_estop_endpoint(new, t))
        return self.s.header(request, r, t)

    def DeregisterEstopEndpoint(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        R = estop_pb2.DeregisterEstopEndpointResponse
        r = R()
        with self.s.lock:
            s = self.s
            s.now()
            if request.target_config_id != s.estop_config.unique_id:
                r.status = R.STATUS_CONFIG_MISMATCH
            elif request.target_endpoint.unique_id not in s.estop_endpoints:
                r.status = R.STATUS_ENDPOINT_MISMATCH
            elif s.robot.motors_on:
                r.status = R.STATUS_MOTORS_ON
            else:
                del s.estop_endpoints[request.target_endpoint.unique_id]
                r.status = R.STATUS_SUCCESS
        return self.s.header(request, r, t)

    def EstopCheckIn(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        R = estop_pb2.EstopCheckInResponse
        r = R()
        with self.s.lock:
            s = self.s
            s.now()
            ep = s.estop_endpoints.get(request.endpoint.unique_id)
            if ep is None:
                r.status = R.STATUS_ENDPOINT_UNKNOWN
                return s.header(request, r, t)
            if ep.challenge is None or (request.challenge, request.response) != (
                ep.challenge,
                ~ep.challenge & 0xFFFFFFFFFFFFFFFF,
            ):
                r.status = R.STATUS_INCORRECT_CHALLENGE_RESPONSE
            else:
                r.status = R.STATUS_OK
                ep.last_valid, ep.level = t, request.stop_level
                why = f"E-Stop from {ep.endpoint.name}"
                if request.stop_level == estop_pb2.ESTOP_LEVEL_CUT:
                    s.robot.cut(t, why)
                elif request.stop_level == estop_pb2.ESTOP_LEVEL_SETTLE_THEN_CUT:
                    s.robot.cut(t, why, settle=True)
            ep.challenge = secrets.randbits(63)
            r.challenge = ep.challenge
            s.now()
        return self.s.header(request, r, t)

    def GetEstopSystemStatus(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = estop_pb2.GetEstopSystemStatusResponse()
        with self.s.lock:
            self.s.now()
            r.status.stop_level = self.s.estop_level(t)
            for ep in self.s.estop_endpoints.values():
                status = r.status.endpoints.add(stop_level=ep.level or estop_pb2.ESTOP_LEVEL_CUT)
                status.endpoint.CopyFrom(ep.endpoint)
        return self.s.header(request, r, t)


class _Power(power_service_pb2_grpc.PowerServiceServicer):
    def __init__(self, s: ServiceState) -> None:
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
                if s.estop_level(t) != estop_pb2.ESTOP_LEVEL_NONE:
                    r.status = power_pb2.STATUS_ESTOPPED
                else:
                    if not s.robot.motors_on:
                        s.robot.events.append(("power_on", request.header.client_name))
                    s.robot.motors_on = True
                    r.status = power_pb2.STATUS_SUCCESS
            elif request.request == power_pb2.PowerCommandRequest.REQUEST_OFF_MOTORS:
                s.robot.cut(t, "power off, cut immediately")
                r.status = power_pb2.STATUS_SUCCESS
            else:
                r.status = power_pb2.STATUS_INTERNAL_ERROR
            s.power_id += 1
            r.power_command_id = s.power_id
        return self.s.header(request, r, t)

    def PowerCommandFeedback(self, request: Any, context: Any) -> Any:
        t = self.s.clock()
        r = power_pb2.PowerCommandFeedbackResponse(status=power_pb2.STATUS_SUCCESS)
        return self.s.header(request, r, t)


class AuthInterceptor(grpc.ServerInterceptor):
    """Every service but auth and robot-id needs ``authorization: Bearer <token>``."""

    def __init__(self, s: ServiceState) -> None:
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


def add_session_services(server: grpc.Server, s: ServiceState) -> None:
    """Register the session services on ``server``, over ``s``."""
    auth_service_pb2_grpc.add_AuthServiceServicer_to_server(_Auth(s), server)
    robot_id_service_pb2_grpc.add_RobotIdServiceServicer_to_server(_RobotId(s), server)
    directory_service_pb2_grpc.add_DirectoryServiceServicer_to_server(_Directory(s), server)
    time_sync_service_pb2_grpc.add_TimeSyncServiceServicer_to_server(_TimeSync(s), server)
    lease_service_pb2_grpc.add_LeaseServiceServicer_to_server(_Lease(s), server)
    estop_service_pb2_grpc.add_EstopServiceServicer_to_server(_Estop(s), server)
    power_service_pb2_grpc.add_PowerServiceServicer_to_server(_Power(s), server)

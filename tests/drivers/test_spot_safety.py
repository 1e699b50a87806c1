"""Spot safety as Boston Dynamics documents it, against the local Spot (issue 18, part 3).

Each test is one behaviour: the E-Stop joins the robot's configuration instead of replacing it;
the lease is acquired, taken only on request; close and Ctrl-C sit and power off; arm
trajectories stay within the SDK's 10 points and carry the arm's limits; the E-Stop endpoint is
deregistered with a timeout; ``SafeRobot.estop()`` over the ``HardwareRobot`` cuts the motors
where ``stop()`` does not.
The local Spot models the robot's side (``spot.robot.events`` records power and posture).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest
from bosdyn.api import lease_pb2
from local_spot import local_spot_config

from locoharv.drivers.hardware import HardwareRobot
from locoharv.drivers.spot import SpotCommandError, SpotDriver
from locoharv.drivers.spot_commands import MAX_ARM_TRAJECTORY_POINTS, arm_joint_move_command
from locoharv.drivers.spot_emulator import SpotEmulator
from locoharv.mission.safety import SafeRobot
from locoharv.robot.spot_constants import ARM_JOINT_ACCEL_LIMITS_RAD_S2, ARM_JOINT_NAMES, ARM_JOINTS
from locoharv.robot.trajectory import JointTrajectory


def _ramp(q0: np.ndarray, q1: np.ndarray, duration: float, n: int) -> JointTrajectory:
    times = np.linspace(0.0, duration, n)
    positions = q0 + (q1 - q0) * (times / duration)[:, None]
    velocities = np.tile((q1 - q0) / duration, (n, 1))
    return JointTrajectory(ARM_JOINT_NAMES, times, positions, velocities)


def _kinds(spot: SpotEmulator, since: int = 0) -> list[str]:
    with spot.services.lock:
        return [kind for kind, _ in spot.robot.events[since:]]


def _sdk_robot(spot: SpotEmulator) -> Any:
    """A bare bosdyn-client session with the local Spot (another client than the driver)."""
    import bosdyn.client

    sdk = bosdyn.client.create_standard_sdk("other-client")
    sdk.load_robot_cert(str(spot.ca_path))
    robot = sdk.create_robot("127.0.0.1")
    robot.update_secure_channel_port(spot.port)
    robot.authenticate("user", "password", timeout=1.0)
    return robot


def _wait_for(condition: Any, timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.05)
    return bool(condition())


# ----------------------------------------------------------------------------------- E-Stop


def test_the_estop_joins_the_tablets_configuration_and_never_cuts_a_standing_robot(
    spot: SpotEmulator,
) -> None:
    # The tablet has its E-Stop registered and the robot powered and standing.
    spot.add_other_client("tablet", lease=False, estop=True, powered=True)
    s = spot.services
    events_before = len(s.robot.events)
    driver = SpotDriver(local_spot_config(spot)).connect()
    with s.lock:
        names = sorted(ep.endpoint.name for ep in s.estop_endpoints.values())
        assert s.estop_config.unique_id == "1"  # the robot's configuration, not a new one
        assert names == ["locoharv-estop", "tablet"]  # the tablet's E-Stop still counts
        roles = {ep.endpoint.role for ep in s.estop_endpoints.values()}
        assert roles == {"PDB_rooted"}
    assert "cut" not in _kinds(spot, events_before)  # the motors were never cut
    assert driver.motors_on()
    driver.close()


def test_replacing_the_estop_configuration_needs_the_flag_and_the_motors_off(
    spot: SpotEmulator,
) -> None:
    spot.add_other_client("tablet", lease=False, estop=True, powered=True)
    s = spot.services
    with pytest.raises(SpotCommandError, match="while the motors are on") as refused:
        SpotDriver(local_spot_config(spot, replace_estop_config=True)).connect()
    assert refused.value.kind == "estop_config"
    with s.lock:
        assert s.robot.motors_on and s.estop_config.unique_id == "1"
        assert [ep.endpoint.name for ep in s.estop_endpoints.values()] == ["tablet"]
    assert "cut" not in _kinds(spot)

    # Motors off (the tablet powered down): the explicit flag replaces the configuration.
    with s.lock:
        s.robot.sit_and_power_off(s.clock(), "tablet")
    driver = SpotDriver(local_spot_config(spot, replace_estop_config=True)).connect()
    with s.lock:
        assert s.estop_config.unique_id == "2"
        assert [ep.endpoint.name for ep in s.estop_endpoints.values()] == ["locoharv-estop"]
    assert driver.motors_on()
    driver.close()


def test_the_local_spot_cuts_the_motors_when_the_configuration_is_replaced(
    spot: SpotEmulator,
) -> None:
    from bosdyn.api import estop_pb2
    from bosdyn.client.estop import EstopClient

    spot.add_other_client("tablet", lease=False, estop=True, powered=True)
    robot = _sdk_robot(spot)
    client = robot.ensure_client(EstopClient.default_service_name)
    active = client.get_config(timeout=1.0)
    config = estop_pb2.EstopConfig()
    config.endpoints.add(role="PDB_rooted", name="other").timeout.FromSeconds(5)
    client.set_config(config, active.unique_id, timeout=1.0)
    s = spot.services
    with s.lock:
        assert not s.robot.motors_on and not s.estop_endpoints  # cut, the tablet forgotten
        assert s.robot.events[-1] == ("cut", "E-Stop configuration replaced")
    robot.shutdown()


def test_a_lost_check_in_of_any_endpoint_stops_the_robot(spot: SpotEmulator) -> None:
    spot.add_other_client("tablet", lease=False, estop=True, estop_timeout_s=0.5)
    driver = SpotDriver(local_spot_config(spot)).connect()
    assert driver.motors_on()
    driver.command_velocity(0.3, 0.0, 0.0)
    spot.drop_other_client("tablet")  # the tablet goes out of range: its check-ins stop
    assert _wait_for(lambda: not spot.robot.motors_on)
    assert spot.robot.events[-2:] == [
        ("sit", "E-Stop check-in missed: tablet"),
        ("cut", "E-Stop check-in missed: tablet"),
    ]
    x = spot.body_xyyaw()[0]
    with pytest.raises(SpotCommandError, match="must be powered on"):
        driver.command_velocity(0.3, 0.0, 0.0)  # commands are refused
    time.sleep(0.2)
    assert spot.body_xyyaw()[0] == pytest.approx(x)  # and nothing moves
    driver.close()


def test_our_own_lost_check_in_stops_the_robot(
    spot: SpotEmulator, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bosdyn.client.estop import EstopEndpoint

    driver = SpotDriver(local_spot_config(spot, estop_timeout_s=0.6)).connect()
    assert driver.motors_on()
    # The check-ins stop reaching the robot (a hung process, a dead link).
    monkeypatch.setattr(EstopEndpoint, "check_in_at_level", lambda self, level, **kw: None)
    assert _wait_for(lambda: not spot.robot.motors_on)
    assert spot.robot.events[-1] == ("cut", "E-Stop check-in missed: locoharv-estop")
    with pytest.raises(SpotCommandError):
        driver.command_velocity(0.3, 0.0, 0.0)
    monkeypatch.undo()
    driver.close()


# ------------------------------------------------------------------------------------ lease


def test_the_lease_is_acquired_and_taken_only_on_request(spot: SpotEmulator) -> None:
    from bosdyn.client.lease import LeaseClient, ResourceAlreadyClaimedError

    tablet_lease = spot.add_other_client("tablet", lease=True, estop=True)
    s = spot.services
    # The local Spot: acquire fails while the tablet holds the lease.
    other = _sdk_robot(spot)
    with pytest.raises(ResourceAlreadyClaimedError):
        other.ensure_client(LeaseClient.default_service_name).acquire(timeout=1.0)
    other.shutdown()

    with pytest.raises(SpotCommandError, match="held by 'tablet'") as refused:
        SpotDriver(local_spot_config(spot)).connect()
    assert refused.value.kind == "lease_claimed"
    with s.lock:
        assert s.lease_owner.client_name == "tablet"
        assert s.lease_ok(tablet_lease).status == lease_pb2.LeaseUseResult.STATUS_OK
        assert len(s.estop_endpoints) == 1  # nothing registered on the way out

    driver = SpotDriver(local_spot_config(spot, take_lease=True)).connect()
    with s.lock:
        assert s.lease_owner.client_name.startswith("locoharv")
        # The tablet is pre-empted: its lease is now older than the active one.
        assert s.lease_ok(tablet_lease).status == lease_pb2.LeaseUseResult.STATUS_OLDER
    assert driver.motors_on()
    driver.close()


# ---------------------------------------------------------------------- close and Ctrl-C


def test_close_sits_and_powers_off_before_letting_go(spot: SpotEmulator) -> None:
    driver = SpotDriver(local_spot_config(spot)).connect()
    assert _kinds(spot) == ["power_on", "stand"]
    driver.close()
    s = spot.services
    with s.lock:
        assert [k for k, _ in s.robot.events] == ["power_on", "stand", "sit", "power_off"]
        assert not s.robot.motors_on
        assert s.lease is None and not s.estop_endpoints  # returned and deregistered
        safe_off = [
            c for c in s.robot.commands if c.full_body_command.HasField("safe_power_off_request")
        ]
        assert len(safe_off) == 1


class _CtrlC:
    """A stop event whose second wait is interrupted by Ctrl-C."""

    def __init__(self) -> None:
        self.calls = 0

    def wait(self, timeout: float | None = None) -> bool:
        self.calls += 1
        if self.calls >= 2:
            raise KeyboardInterrupt
        time.sleep(timeout or 0.0)
        return False


def test_ctrl_c_during_a_follow_stops_sits_and_powers_off(spot: SpotEmulator) -> None:
    s = spot.services
    with pytest.raises(KeyboardInterrupt), SpotDriver(local_spot_config(spot)).connect() as driver:
        goal = np.array([0.0, -1.2, 1.8, 0.0, 0.6, 0.0])
        driver.follow_arm(_ramp(driver.arm_joint_positions(), goal, 3.0, 31), _CtrlC())  # type: ignore[arg-type]
    with s.lock:
        stops = [
            i
            for i, c in enumerate(s.robot.commands)
            if c.full_body_command.HasField("stop_request")
        ]
        arms = [
            i
            for i, c in enumerate(s.robot.commands)
            if c.synchronized_command.HasField("arm_command")
        ]
        assert stops and stops[0] > arms[0]  # the follow was stopped ...
        assert [k for k, _ in s.robot.events] == ["power_on", "stand", "sit", "power_off"]
        assert s.robot.arm_motion is None  # ... and the arm did not finish on its own
        assert s.lease is None and not s.estop_endpoints
    assert not np.allclose(spot.arm_q(), goal, atol=1e-3)


def test_ctrl_c_while_connecting_powers_off_again(
    spot: SpotEmulator, monkeypatch: pytest.MonkeyPatch
) -> None:
    import bosdyn.client.robot_command

    def interrupted(*args: Any, **kwargs: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(bosdyn.client.robot_command, "blocking_stand", interrupted)
    with pytest.raises(KeyboardInterrupt):
        SpotDriver(local_spot_config(spot)).connect()
    s = spot.services
    with s.lock:
        assert [k for k, _ in s.robot.events] == ["power_on", "power_off"]
        assert s.lease is None and not s.estop_endpoints


# ------------------------------------------------------------------------- arm trajectories


def test_arm_trajectories_stay_within_the_sdk_limit_and_carry_the_arm_limits(
    spot: SpotEmulator,
) -> None:
    from bosdyn.client.exceptions import ResponseError

    driver = SpotDriver(local_spot_config(spot)).connect()
    goal = np.array([0.0, -1.2, 1.8, 0.0, 0.6, 0.0])
    report = driver.follow_arm(_ramp(driver.arm_joint_positions(), goal, 2.4, 25))
    assert report.completed and report.commands == 25
    np.testing.assert_allclose(spot.arm_q(), goal, atol=1e-9)
    s = spot.services
    limits = (min(j.velocity for j in ARM_JOINTS), min(ARM_JOINT_ACCEL_LIMITS_RAD_S2))
    with s.lock:
        arm = [c for c in s.robot.commands if c.synchronized_command.HasField("arm_command")]
        sizes = [
            len(c.synchronized_command.arm_command.arm_joint_move_command.trajectory.points)
            for c in arm
        ]
        assert sizes == [10, 10, 7] and max(sizes) <= MAX_ARM_TRAJECTORY_POINTS
        assert s.robot.arm_limits == [limits] * 3

    # The local Spot refuses a trajectory longer than the SDK's limit, as the robot does.
    command = arm_joint_move_command(_ramp(goal, goal, 1.0, MAX_ARM_TRAJECTORY_POINTS))
    trajectory = command.synchronized_command.arm_command.arm_joint_move_command.trajectory
    trajectory.points.add().CopyFrom(trajectory.points[-1])
    with pytest.raises(ResponseError, match="InvalidRequest") as refused:
        driver._command.robot_command(command, timeout=1.0)
    assert "at most 10" in refused.value.response.message
    with s.lock:
        assert len(s.robot.arm_limits) == 3  # not accepted
    driver.close()


# ----------------------------------------------------------------------------- deregister


def test_the_estop_endpoint_is_deregistered_with_the_rpc_timeout(
    spot: SpotEmulator, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bosdyn.client.estop import EstopClient

    calls: list[dict[str, Any]] = []
    deregister = EstopClient.deregister

    def spy(self: EstopClient, *args: Any, **kwargs: Any) -> Any:
        calls.append(kwargs)
        return deregister(self, *args, **kwargs)

    monkeypatch.setattr(EstopClient, "deregister", spy)
    driver = SpotDriver(local_spot_config(spot, rpc_timeout_s=0.8)).connect()
    driver.close()
    assert calls == [{"timeout": 0.8}]
    assert not spot.services.estop_endpoints  # and it went through (motors off first)


# ------------------------------------------------------------------- SafeRobot.estop()


class _Servos:
    """The dual arm's bus, absent: the E-Stop is about Spot here."""

    def __init__(self) -> None:
        self.stops = 0

    def stop(self) -> None:
        self.stops += 1

    def close(self) -> None:
        pass


@pytest.mark.parametrize("level", [None, "cut"])
def test_safe_robot_estop_cuts_the_motors_where_stop_does_not(
    spot: SpotEmulator, level: str | None
) -> None:
    # None: the default, settle_then_cut.
    driver = SpotDriver(
        local_spot_config(spot, **({"estop_level": level} if level else {}))
    ).connect()
    servos = _Servos()
    robot = HardwareRobot(driver, servos, camera=None, camera_source="none")  # type: ignore[arg-type]
    safe = SafeRobot(robot, watchdog_thread=False)
    events = len(spot.robot.events)
    driver.command_velocity(0.3, 0.0, 0.0)
    safe.stop()  # a normal stop: the robot stands still, powered
    assert spot.robot.motors_on and _kinds(spot, events) == []

    safe.estop("operator")
    assert not spot.robot.motors_on and servos.stops == 2  # the servos stop too
    expected = ["cut"] if level == "cut" else ["sit", "cut"]
    assert _kinds(spot, events) == expected
    assert spot.robot.events[-1] == ("cut", "E-Stop from locoharv-estop")
    with pytest.raises(SpotCommandError):
        driver.command_velocity(0.3, 0.0, 0.0)
    time.sleep(0.5)  # the check-in thread keeps asserting the stop: it holds
    with spot.services.lock:
        assert spot.services.estop_level(spot.services.clock()) == (1 if level == "cut" else 2)

    safe.release()  # released: the motors stay off until powered on again
    assert not spot.robot.motors_on
    driver.power_on_and_stand()
    assert driver.motors_on()
    driver.close()


def test_estop_reaches_the_robot_from_another_thread_during_a_follow(spot: SpotEmulator) -> None:
    driver = SpotDriver(local_spot_config(spot)).connect()
    goal = np.array([0.0, -1.2, 1.8, 0.0, 0.6, 0.0])
    threading.Timer(0.5, driver.estop).start()
    report = driver.follow_arm(_ramp(driver.arm_joint_positions(), goal, 3.0, 31))
    assert not report.completed  # the arm stopped with the motors
    assert not spot.robot.motors_on and spot.robot.events[-1][0] == "cut"
    driver.close()

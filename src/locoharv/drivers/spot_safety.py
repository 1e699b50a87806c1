"""Spot safety as Boston Dynamics documents it: the body lease, the E-Stop endpoint and a safe
power off, for :class:`~locoharv.drivers.spot.SpotDriver` (docs/hardware.md, "Spot safety").

- :func:`open_lease` *acquires* the body lease (``LeaseClient.acquire`` fails with
  ``ResourceAlreadyClaimedError`` while the tablet or another client holds it); ``take_lease``
  takes it instead, which pre-empts the holder.
- :class:`EstopSession` *joins* the robot's active E-Stop configuration as one more endpoint
  (``EstopClient.get_config``, ``register`` against its ``unique_id`` in its ``PDB_rooted``
  role), so the tablet's E-Stop keeps working. ``replace_estop_config`` replaces the
  configuration (what ``EstopEndpoint.force_simple_setup`` does), refused here while the motors
  are on: "by setting a configuration, any currently registered endpoints are forgotten about.
  This means the robot will behave as if the CUT stop level was sent" (Spot SDK,
  docs/concepts/estop_service.md). Its ``estop`` asserts ``SETTLE_THEN_CUT`` or ``CUT``
  through the check-in thread, so the stop holds; ``close`` deregisters with a timeout.
- :func:`safe_power_off` sits the robot and then powers it off
  (``Robot.power_off(cut_immediately=False)``: a ``SafePowerOffCommand``).
"""

from __future__ import annotations

import logging
from typing import Any

from locoharv.drivers.spot_config import SpotCommandError, SpotConfig

__all__ = ["SAFE_POWER_OFF_TIMEOUT_S", "EstopSession", "open_lease", "safe_power_off"]

log = logging.getLogger(__name__)

# How long a safe power off may take (the robot sits first) [s].
SAFE_POWER_OFF_TIMEOUT_S = 20.0


def open_lease(robot: Any, config: SpotConfig) -> Any:
    """Acquire the body lease (or take it with ``config.take_lease``) and keep it alive.

    Returns:
        The ``LeaseKeepAlive`` (it returns the lease when shut down).

    Raises:
        SpotCommandError: ``kind="lease_claimed"``: another client holds the lease.
    """
    from bosdyn.client.lease import LeaseClient, LeaseKeepAlive, ResourceAlreadyClaimedError

    lease_client = robot.ensure_client(LeaseClient.default_service_name)
    if config.take_lease:
        lease_client.take(timeout=config.rpc_timeout_s)
        log.warning("Spot: body lease taken (spot.take_lease); its previous holder lost it")
    else:
        try:
            lease_client.acquire(timeout=config.rpc_timeout_s)
        except ResourceAlreadyClaimedError as exc:
            owner = exc.response.lease_owner.client_name or "another client"
            raise SpotCommandError(
                f"Spot's body lease is held by {owner!r} (the tablet?): release it there, "
                "or set spot.take_lease: true to take it",
                kind="lease_claimed",
            ) from exc
    return LeaseKeepAlive(lease_client, must_acquire=False, return_at_exit=True)


class EstopSession:
    """This client's E-Stop endpoint, registered and checking in (module docstring).

    Attributes:
        endpoint: the registered ``bosdyn.client.estop.EstopEndpoint``.
        keepalive: its ``EstopKeepAlive`` (the check-in thread).
        config_id: the E-Stop configuration it is registered in.
    """

    def __init__(self, endpoint: Any, keepalive: Any, config_id: str, config: SpotConfig) -> None:
        self.endpoint = endpoint
        self.keepalive = keepalive
        self.config_id = config_id
        self.config = config

    @classmethod
    def open(cls, robot: Any, config: SpotConfig) -> EstopSession:
        """Register an endpoint in the active configuration (or, with
        ``replace_estop_config`` and the motors off, in a new one holding only it), seed its
        challenge and start the check-ins.

        Raises:
            SpotCommandError: ``kind="estop_config"``: a replacement while powered, or no
                configuration to join.
        """
        from bosdyn.api import estop_pb2
        from bosdyn.client.estop import EstopClient, EstopEndpoint, EstopKeepAlive

        t = config.rpc_timeout_s
        client = robot.ensure_client(EstopClient.default_service_name)
        endpoint = EstopEndpoint(client, f"{config.client_name}-estop", config.estop_timeout_s)
        active = client.get_config(timeout=t)
        if config.replace_estop_config:
            if robot.is_powered_on(timeout=t):
                raise SpotCommandError(
                    "spot.replace_estop_config: refusing to replace the E-Stop configuration "
                    "while the motors are on (replacing it cuts them); power off first",
                    kind="estop_config",
                )
            replacement = estop_pb2.EstopConfig()
            replacement.endpoints.add().CopyFrom(endpoint.to_proto())
            active = client.set_config(replacement, active.unique_id, timeout=t)
            log.warning("Spot: E-Stop configuration replaced; other E-Stop endpoints are gone")
        if not active.endpoints:
            raise SpotCommandError(
                "Spot's E-Stop configuration has no endpoint to join; set "
                "spot.replace_estop_config: true (with the motors off) to make one",
                kind="estop_config",
            )
        roles = [e.role for e in active.endpoints]
        required = EstopEndpoint.REQUIRED_ROLE
        endpoint.role = required if required in roles else roles[0]
        # EstopEndpoint.register() drops its keywords (no RPC timeout) and seeds the challenge
        # with a CUT check-in; register through the client and seed at NONE (an endpoint's
        # first check-in never answers a challenge, so the robot ignores its level).
        endpoint.from_proto(client.register(active.unique_id, endpoint, timeout=t))
        session = cls(endpoint, None, active.unique_id, config)
        try:
            endpoint.allow(timeout=t)
            session.keepalive = EstopKeepAlive(
                endpoint, rpc_timeout_seconds=min(t, config.estop_timeout_s)
            )
        except BaseException:
            session.close()
            raise
        return session

    def estop(self) -> None:
        """Assert ``config.estop_level`` (``SETTLE_THEN_CUT``: sit, then cut; ``CUT``: cut now);
        the check-in thread keeps asserting it until :meth:`release`."""
        if self.config.estop_level == "cut":
            self.keepalive.stop()
        else:
            self.keepalive.settle_then_cut()

    def release(self) -> None:
        """Check in at NONE again (the motors stay off until powered on)."""
        self.keepalive.allow()

    def close(self) -> None:
        """Stop the check-ins and deregister; never raises (the robot refuses to deregister
        an endpoint while its motors are on: power off first)."""
        if self.keepalive is not None:
            try:
                self.keepalive.shutdown()
            except Exception:  # teardown of a dead session must not fail
                log.debug("E-Stop keep-alive shutdown failed", exc_info=True)
            self.keepalive = None
        try:
            # EstopEndpoint.deregister(**kwargs) drops its keywords (bosdyn-client 5.2), so
            # the call goes to the client, where the timeout is kept.
            self.endpoint.client.deregister(
                self.config_id, self.endpoint, timeout=self.config.rpc_timeout_s
            )
        except Exception:
            log.debug("E-Stop deregister failed", exc_info=True)


def safe_power_off(robot: Any, config: SpotConfig) -> bool:
    """Sit, then power the motors off (``SafePowerOffCommand``); never raises.

    Returns:
        True when the motors are off (or were), False when the robot could not be told (its
        E-Stop endpoint's timeout then settles and cuts it).
    """
    try:
        if not robot.is_powered_on(timeout=config.rpc_timeout_s):
            return True
        robot.power_off(
            cut_immediately=False,
            timeout_sec=SAFE_POWER_OFF_TIMEOUT_S,
            timeout=config.rpc_timeout_s,
        )
        log.info("Spot sat down and powered off")
        return True
    except Exception as exc:  # a failing power off must not hide why we are closing
        log.error(
            "Spot safe power off failed (%s); its E-Stop endpoint settles and cuts the motors "
            "%.1f s after the check-ins stop",
            exc, config.estop_timeout_s,
        )  # fmt: skip
        return False

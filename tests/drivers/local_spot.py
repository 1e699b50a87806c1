"""A driver config for the local Spot (tests/drivers: ``from local_spot import ...``)."""

from __future__ import annotations

from locoharv.drivers.spot import SpotConfig
from locoharv.drivers.spot_emulator import SpotEmulator


def local_spot_config(emulator: SpotEmulator, **kw: object) -> SpotConfig:
    """A driver config for ``emulator`` (loopback, its TLS certificate, 1 s timeouts), ``kw``
    over it."""
    base: dict[str, object] = dict(
        hostname="127.0.0.1",
        port=emulator.port,
        password="password",
        ca_cert=str(emulator.ca_path),
        estop_timeout_s=1.0,
        rpc_timeout_s=1.0,
    )
    base.update(kw)
    return SpotConfig(**base)  # type: ignore[arg-type]

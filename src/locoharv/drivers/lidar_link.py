"""The LiDAR on Spot's back as the hardware robot reads it: where its packets arrive
(:class:`LidarLinkConfig`) and a reader that keeps the latest revolution (:class:`LatestScan`),
stamped with its capture time. The packets are decoded by ``drivers.velodyne``."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace
from typing import Any

from locoharv.errors import LocoHarvError

__all__ = ["LatestScan", "LidarLinkConfig"]


@dataclass(frozen=True)
class LidarLinkConfig:
    """Where the LiDAR's data packets arrive.

    Attributes:
        host: the address to receive on (``0.0.0.0``: any; the emulator sends to loopback).
        port: the UDP data port (2368: Velodyne's factory setting, HDL-32E manual).
        timeout_s: no complete revolution for this long is an error [s].
        host_time: the sensor's clock is the computer's wall clock (synchronised by GPS/PPS or
            PTP, as the HDL-32E's time past the hour can be; the SITL rig's is): a revolution
            is stamped with its capture time from its packets. False: with its arrival time.
    """

    host: str = "127.0.0.1"
    port: int = 2368
    timeout_s: float = 2.0
    host_time: bool = False


class LatestScan:
    """The LiDAR driver read on a thread of its own, keeping the latest revolution: a sensor
    spins whether or not anyone asks, and a caller wants the newest scan, not the oldest one
    queued in the socket.

    Args:
        config: where the packets arrive.
    """

    def __init__(self, config: LidarLinkConfig) -> None:
        self.config = config
        self._scan: Any = None
        self._error: Exception | None = None
        self._new = threading.Condition()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._driver: Any = None

    def start(self) -> LatestScan:
        """Open the driver and wait for the first revolution.

        Raises:
            LocoHarvError: no revolution within ``config.timeout_s``.
        """
        from locoharv.drivers.velodyne import VelodyneLidar

        c = self.config
        self._driver = VelodyneLidar(host=c.host, port=c.port, timeout_s=c.timeout_s)
        self._thread = threading.Thread(target=self._run, name="lidar", daemon=True)
        self._thread.start()
        try:
            self.latest()
        except Exception:
            self.close()  # the port is free again for the next attempt
            raise
        return self

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                scan = self._driver.scan()
                scan = replace(scan, time=self._capture_time(float(scan.time)))
                error = None
            except Exception as exc:  # reported to the reader
                scan, error = None, exc
            with self._new:
                if scan is not None:
                    self._scan = scan
                self._error = error
                self._new.notify_all()

    def _capture_time(self, past_hour_s: float) -> float:
        """A revolution's time on the monotonic clock [s]: from its packets' time past the hour
        (``host_time``), else its arrival."""
        now_mono = time.monotonic()
        if not self.config.host_time:
            return now_mono
        now_wall = time.time()
        hour = math.floor(now_wall / 3600.0) * 3600.0
        wall = hour + math.fmod(past_hour_s, 3600.0)
        if wall > now_wall + 1.0:  # stamped in the last hour, read in this one
            wall -= 3600.0
        return wall - now_wall + now_mono

    def latest(self, after: float = -math.inf) -> Any:
        """The latest complete revolution captured at or after ``after`` [s, monotonic] (waits
        for one: the first, or the next after a motion).

        Raises:
            LocoHarvError: no such revolution within ``config.timeout_s``; the driver's error
                (no packets) while waiting.
        """
        deadline = time.monotonic() + self.config.timeout_s
        with self._new:
            while self._scan is None or float(self._scan.time) < after:
                if self._error is not None and self._scan is None:
                    raise LocoHarvError(str(self._error)) from self._error
                left = deadline - time.monotonic()
                if left <= 0:
                    what = "" if self._scan is None else " captured after the last motion"
                    raise LocoHarvError(
                        f"no LiDAR revolution{what} on udp/{self.config.port} in "
                        f"{self.config.timeout_s:.1f} s: is the sensor (or `locoharv emulate "
                        "--twin`) running?"
                    )
                self._new.wait(left)
            return self._scan

    def close(self) -> None:
        """Stop reading and close the driver."""
        self._closed.set()
        if self._driver is not None:
            self._driver.close()
        if self._thread is not None:
            self._thread.join(timeout=self.config.timeout_s + 1.0)

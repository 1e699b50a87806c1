"""A servo-bus emulator: N virtual LX-16A servos answering the protocol on a pseudo-terminal.

The driver opens ``emulator.port`` (the pty's slave side) exactly as it would open the bus
linker's ``/dev/ttyUSB0``; the emulator reads and writes the master side. Every packet it
receives is kept in ``received`` so tests can check what left the driver.

Each virtual servo moves linearly towards its MOVE_TIME_WRITE target so that it arrives after
the commanded time, but never faster than the servo's no-load speed (``SERVO.max_speed`` from
the dual-arm constants). Faults, for tests and bring-up rehearsal:

- ``latency_s``: every reply leaves this long after its request [s];
- ``drop_rate`` / ``drop_next(n)``: a reply loses one byte;
- ``corrupt_rate`` / ``corrupt_next(n)``: a reply's checksum is flipped;
- ``silence(servo_id)``: that servo stops answering (its writes are still recorded);
- ``echo``: every byte sent by the host comes back first, as on a half-duplex wire whose
  transmitter is not masked from the receiver.

It runs as a thread (``start``/``stop`` or a ``with`` block) or as a process
(``python -m locoharv.drivers.lx16a_emulator --servos 12``, which calls ``serve``).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from locoharv.drivers import lx16a_protocol as proto
from locoharv.robot.dual_arm_constants import SERVO

__all__ = ["Lx16aEmulator", "VirtualServo", "serve"]

log = logging.getLogger(__name__)

# No-load speed of the servo in ticks [ticks/s] (about 1480 at the paper's 7 V supply).
SPEED_TICKS_PER_S = proto.rad_to_ticks(SERVO.max_speed)
# Supply voltage [mV] and temperature [°C] a healthy servo reports.
_NOMINAL_VIN_MV = 7000
_NOMINAL_TEMP_C = 35
# How often the emulator loop wakes up with nothing to read [s].
_POLL_S = 0.002


@dataclass
class VirtualServo:
    """The state of one emulated servo.

    Attributes:
        servo_id: bus id.
        start_ticks: position at the start of the current move [ticks].
        target_ticks: goal of the current move [ticks].
        start_time: when the current move started [s, emulator clock].
        move_time_s: commanded move time [s].
        vin_mv: supply voltage it reports [mV].
        temp_c: temperature it reports [°C].
        answering: replies to reads (False: a dead servo or a broken wire).
        loaded: torque on (LOAD_OR_UNLOAD_WRITE 1).
        stop_ticks: an object in the way (a stem between the pincher's jaws): a move towards
            and past it stops there [ticks]; None: nothing in the way.
    """

    servo_id: int
    start_ticks: float
    target_ticks: float
    start_time: float = 0.0
    move_time_s: float = 0.0
    vin_mv: int = _NOMINAL_VIN_MV
    temp_c: int = _NOMINAL_TEMP_C
    answering: bool = True
    loaded: bool = True
    stop_ticks: float | None = None

    def position(self, now: float) -> float:
        """Position at ``now`` [ticks]: linear towards the target, capped at the no-load speed,
        and held at ``stop_ticks`` if that lies on the way."""
        delta = self.target_ticks - self.start_ticks
        if delta == 0.0:
            return self.target_ticks
        duration = max(self.move_time_s, abs(delta) / SPEED_TICKS_PER_S)
        s = min(1.0, max(0.0, (now - self.start_time) / duration))
        p = self.start_ticks + s * delta
        stop = self.stop_ticks
        if stop is not None:
            # The object is met from the side the servo started on, moving across it.
            free = 1.0 if self._free_side >= 0 else -1.0
            if delta * free < 0 and (self.start_ticks - stop) * free >= 0:
                p = max(p, stop) if free > 0 else min(p, stop)
        return p

    def __post_init__(self) -> None:
        stop = self.stop_ticks
        self._free_side = 0.0 if stop is None else float(np.sign(self.start_ticks - stop) or 1.0)

    def move(self, target_ticks: float, move_time_s: float, now: float) -> None:
        """Start a move from where it is now."""
        self.start_ticks = self.position(now)
        self.target_ticks = target_ticks
        self.start_time = now
        self.move_time_s = move_time_s

    def halt(self, now: float) -> None:
        """MOVE_STOP: hold the current position."""
        self.start_ticks = self.target_ticks = self.position(now)
        self.move_time_s = 0.0


class Lx16aEmulator:
    """Virtual LX-16A servos on a pseudo-terminal.

    Args:
        servo_ids: bus ids of the servos on the bus.
        initial_ticks: starting position of each servo [ticks] (500, mid-range, by default).
        latency_s: delay of every reply [s].
        drop_rate: probability that a reply loses one byte [1].
        corrupt_rate: probability that a reply's checksum is wrong [1].
        echo: echo the host's bytes back (half-duplex wire).
        rng: random stream for the probabilistic faults (seeded for determinism).
        clock: time source for the servos' motion [s].
        stops: per servo id, an object in its way [ticks] (``VirtualServo.stop_ticks``).
    """

    def __init__(
        self,
        servo_ids: Iterable[int],
        *,
        initial_ticks: float | dict[int, float] = 500.0,
        latency_s: float = 0.0,
        drop_rate: float = 0.0,
        corrupt_rate: float = 0.0,
        echo: bool = False,
        rng: np.random.Generator | None = None,
        clock: Callable[[], float] = time.monotonic,
        stops: dict[int, float] | None = None,
    ) -> None:
        self.clock = clock
        now = clock()
        self.servos: dict[int, VirtualServo] = {}
        for sid in servo_ids:
            ticks = initial_ticks[sid] if isinstance(initial_ticks, dict) else initial_ticks
            stop = None if stops is None else stops.get(sid)
            self.servos[sid] = VirtualServo(sid, float(ticks), float(ticks), now, stop_ticks=stop)
        self.latency_s = latency_s
        self.drop_rate = drop_rate
        self.corrupt_rate = corrupt_rate
        self.echo = echo
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._drop_next = 0
        self._corrupt_next = 0
        self.received: list[proto.Packet] = []
        self.checksum_errors = 0
        self._parser = proto.PacketParser()
        self._outbox: list[tuple[float, bytes]] = []  # (due time [s], bytes)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master, self._slave = os.openpty()
        # Raw mode at once: the line discipline must neither echo nor translate bytes, even
        # before the driver opens the port and sets it raw itself.
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)

    # ------------------------------------------------------------------ fault injection
    def drop_next(self, n: int = 1) -> None:
        """The next ``n`` replies each lose one byte."""
        with self._lock:
            self._drop_next += n

    def corrupt_next(self, n: int = 1) -> None:
        """The next ``n`` replies carry a wrong checksum."""
        with self._lock:
            self._corrupt_next += n

    def silence(self, servo_id: int, silent: bool = True) -> None:
        """Servo ``servo_id`` stops (or resumes) answering."""
        with self._lock:
            self.servos[servo_id].answering = not silent

    def position_ticks(self, servo_id: int) -> float:
        """Where servo ``servo_id`` is now [ticks]."""
        with self._lock:
            return self.servos[servo_id].position(self.clock())

    def writes(self, command: int = proto.Command.MOVE_TIME_WRITE) -> list[proto.Packet]:
        """The received packets carrying ``command`` (MOVE_TIME_WRITE by default)."""
        with self._lock:
            return [pk for pk in self.received if pk.command == command]

    # ------------------------------------------------------------------ running
    def start(self) -> Lx16aEmulator:
        """Serve in a daemon thread until ``stop``."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self.run, name="lx16a-emulator", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving (the pty stays open until ``close``)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        """Stop and close the pty."""
        self.stop()
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> Lx16aEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self) -> None:
        """Serve in the calling thread until ``stop`` (or the pty closes)."""
        while not self._stop.is_set():
            timeout = _POLL_S
            with self._lock:
                if self._outbox:
                    timeout = max(0.0, min(timeout, self._outbox[0][0] - time.monotonic()))
            try:
                ready, _, _ = select.select([self._master], [], [], timeout)
                data = os.read(self._master, 4096) if ready else b""
            except OSError:  # pty closed
                return
            if data:
                if self.echo:
                    self._write(data)
                self._handle_bytes(data)
            self._flush_due()

    # ------------------------------------------------------------------ protocol
    def _write(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except OSError:
            log.debug("pty closed while writing")

    def _flush_due(self) -> None:
        now = time.monotonic()
        with self._lock:
            due = [b for t, b in self._outbox if t <= now]
            self._outbox = [(t, b) for t, b in self._outbox if t > now]
        for b in due:
            self._write(b)

    def _handle_bytes(self, data: bytes) -> None:
        with self._lock:
            before = self._parser.checksum_errors
            packets = self._parser.feed(data)
            self.checksum_errors += self._parser.checksum_errors - before
            for pk in packets:
                self.received.append(pk)
                reply = self._apply(pk)
                if reply is not None:
                    self._outbox.append((time.monotonic() + self.latency_s, self._fault(reply)))

    def _apply(self, pk: proto.Packet) -> bytes | None:
        """Execute one packet on the servos; the reply frame, if the command has one."""
        now = self.clock()
        if pk.servo_id == proto.BROADCAST_ID:
            targets = list(self.servos.values())
        elif pk.servo_id in self.servos:
            targets = [self.servos[pk.servo_id]]
        else:
            return None
        cmd = pk.command
        if cmd == proto.Command.MOVE_TIME_WRITE:
            ticks, ms = proto.decode_move_time(pk.params)
            for s in targets:
                s.move(float(ticks), ms / 1000.0, now)
            return None
        if cmd == proto.Command.MOVE_STOP:
            for s in targets:
                s.halt(now)
            return None
        if cmd == proto.Command.LOAD_OR_UNLOAD_WRITE:
            for s in targets:
                s.loaded = bool(pk.params[:1] == b"\x01")
            return None
        if len(targets) != 1 or not targets[0].answering:  # reads are never broadcast
            return None
        s = targets[0]
        if cmd == proto.Command.POS_READ:
            value = round(s.position(now)).to_bytes(2, "little", signed=True)
        elif cmd == proto.Command.VIN_READ:
            value = s.vin_mv.to_bytes(2, "little")
        elif cmd == proto.Command.TEMP_READ:
            value = bytes((s.temp_c,))
        elif cmd == proto.Command.MOVE_TIME_READ:
            value = proto.move_time_params(round(s.target_ticks), round(s.move_time_s * 1000))
        else:
            return None
        return proto.encode(s.servo_id, cmd, value)

    def _fault(self, frame: bytes) -> bytes:
        """Apply the configured reply faults to ``frame`` (lock held)."""
        if self._corrupt_next > 0 or (self.corrupt_rate and self._rng.random() < self.corrupt_rate):
            self._corrupt_next = max(0, self._corrupt_next - 1)
            frame = frame[:-1] + bytes((frame[-1] ^ 0x5A,))
        if self._drop_next > 0 or (self.drop_rate and self._rng.random() < self.drop_rate):
            self._drop_next = max(0, self._drop_next - 1)
            i = int(self._rng.integers(2, len(frame)))  # keep the header: a lost body byte
            frame = frame[:i] + frame[i + 1 :]
        return frame


def serve(
    servo_ids: Sequence[int],
    *,
    latency_s: float = 0.0,
    drop_rate: float = 0.0,
    corrupt_rate: float = 0.0,
    echo: bool = False,
    seed: int = 0,
    on_ready: Callable[[str], None] | None = None,
    stop: threading.Event | None = None,
) -> None:
    """Run an emulator in the calling thread until ``stop`` is set (or KeyboardInterrupt).

    Args:
        servo_ids: bus ids of the virtual servos.
        latency_s: reply delay [s].
        drop_rate: probability that a reply loses a byte [1].
        corrupt_rate: probability that a reply's checksum is wrong [1].
        echo: echo the host's bytes (half-duplex wire).
        seed: seed of the fault stream.
        on_ready: called with the serial port path once the port exists (the CLI prints it).
        stop: event that ends the service.
    """
    emulator = Lx16aEmulator(
        servo_ids,
        latency_s=latency_s,
        drop_rate=drop_rate,
        corrupt_rate=corrupt_rate,
        echo=echo,
        rng=np.random.default_rng(seed),
    )
    log.info("LX-16A emulator with servos %s on %s", list(servo_ids), emulator.port)
    if on_ready is not None:
        on_ready(emulator.port)
    emulator.start()
    stop = stop if stop is not None else threading.Event()
    try:
        while not stop.wait(0.1):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        emulator.close()


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m locoharv.drivers.lx16a_emulator``: serve until Ctrl-C, print the port."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--servos", type=int, default=12, help="servos with ids 1..N")
    parser.add_argument("--latency", type=float, default=0.0, help="reply delay [s]")
    parser.add_argument("--drop-rate", type=float, default=0.0)
    parser.add_argument("--corrupt-rate", type=float, default=0.0)
    parser.add_argument("--echo", action="store_true", help="echo host bytes (half-duplex)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    serve(
        range(1, args.servos + 1),
        latency_s=args.latency,
        drop_rate=args.drop_rate,
        corrupt_rate=args.corrupt_rate,
        echo=args.echo,
        on_ready=lambda port: print(port, flush=True),  # the one line a parent process reads
    )


if __name__ == "__main__":
    main()

"""Keyboard teleoperation for interactive runs in a terminal.

Keys (held velocity commands, as on Spot's tablet in "walk" mode):

====== ==========================================
key    action
====== ==========================================
w / s  walk forward / backward
a / d  step left / right
q / e  turn left / right
space  stop
h      harvest: start (or re-run) the framework here
g      give up on this fruit (at a prompt)
====== ==========================================

:class:`KeyboardTeleop` implements :class:`~locoharv.mission.operator.Operator`. It reads keys
from a *key source*, ``keys(timeout_s) -> str | None``, so tests inject a scripted one and a
terminal run uses :class:`TerminalKeys` (termios raw mode + ``select``; POSIX terminals only).
"""

from __future__ import annotations

import logging
import math
import select
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np

from locoharv.mission.locator import FruitEstimate
from locoharv.mission.operator import (
    Prompt,
    Reaction,
    TargetHint,
    nearest_fruit_hint,
    planar_pose,
)
from locoharv.robot.interface import Robot

__all__ = ["KEY_MOTION", "KeyboardTeleop", "ScriptedKeys", "TeleopConfig", "TerminalKeys"]

logger = logging.getLogger(__name__)

KeySource = Callable[[float], str | None]

# Unit command per key: (vx, vy, wz) as fractions of the configured speeds (shared with the
# console's drive buttons).
KEY_MOTION: dict[str, tuple[float, float, float]] = {
    "w": (1.0, 0.0, 0.0),
    "s": (-1.0, 0.0, 0.0),
    "a": (0.0, 1.0, 0.0),
    "d": (0.0, -1.0, 0.0),
    "q": (0.0, 0.0, 1.0),
    "e": (0.0, 0.0, -1.0),
    " ": (0.0, 0.0, 0.0),
}
HELP = "w/s forward/back, a/d left/right, q/e turn, space stop, h harvest here, g give up"


@dataclass(frozen=True)
class TeleopConfig:
    """Speeds and timing of the keyboard teleop.

    Attributes:
        speed_m_s: walking speed per key press [m/s].
        yaw_rate_rad_s: turning rate [rad/s].
        period_s: control period: keys are polled and the robot advanced this often [s].
        timeout_s: an interaction ends by itself after this long (robot time) [s]; a prompt
            then counts as given up.
    """

    speed_m_s: float = 0.3
    yaw_rate_rad_s: float = 0.4
    period_s: float = 0.1
    timeout_s: float = 600.0


class KeyboardTeleop:
    """The operator at a keyboard.

    Args:
        keys: the key source, ``keys(timeout_s) -> key or None``.
        config: speeds and timing.
        show: how messages reach the person (default: the logger at WARNING, which the CLI
            shows).
    """

    def __init__(
        self,
        keys: KeySource,
        config: TeleopConfig | None = None,
        show: Callable[[str], None] | None = None,
    ) -> None:
        self.keys = keys
        self.config = config or TeleopConfig()
        self.show = show or logger.warning

    def _drive(self, robot: Robot) -> str:
        """Drive until ``h`` or ``g``; returns the key that ended it (``timeout`` if none)."""
        c = self.config
        t_end = robot.time() + c.timeout_s
        command = (0.0, 0.0, 0.0)
        ended = "timeout"
        while robot.time() < t_end:
            key = self.keys(c.period_s)
            if key is not None:
                key = key.lower()
                if key in ("h", "g"):
                    ended = key
                    break
                if key in KEY_MOTION:
                    ux, uy, uw = KEY_MOTION[key]
                    command = (ux * c.speed_m_s, uy * c.speed_m_s, uw * c.yaw_rate_rad_s)
            robot.command_base(*command)
            robot.wait(c.period_s)
        robot.command_base(0.0, 0.0, 0.0)
        return ended

    def choose(
        self, robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
    ) -> TargetHint | None:
        """The nearest fruit the camera shows (the person drives there and may pick another)."""
        return nearest_fruit_hint(robot, estimates, standoff_m)

    def drive_to_standoff(self, robot: Robot, target_hint: TargetHint | None) -> None:
        """Let the person drive to the tree; ``h`` starts the harvest."""
        label = target_hint.label if target_hint is not None else "the fruit"
        self.show(f"drive to {label} and press h to harvest ({HELP})")
        self._drive(robot)

    def on_prompt(self, robot: Robot, prompt: Prompt) -> Reaction:
        """Show the prompt, let the person drive; ``h`` re-runs, ``g`` gives up."""
        self.show(f"{prompt.message} ({HELP})")
        x0, y0, yaw0 = planar_pose(robot.body_pose())
        ended = self._drive(robot)
        if ended != "h":
            return Reaction.give_up()
        x, y, yaw = planar_pose(robot.body_pose())
        c, s = math.cos(yaw0), math.sin(yaw0)
        dx, dy = c * (x - x0) + s * (y - y0), -s * (x - x0) + c * (y - y0)
        dyaw = (yaw - yaw0 + math.pi) % (2 * math.pi) - math.pi
        if float(np.hypot(dx, dy)) < 0.01 and abs(dyaw) < math.radians(1.0):
            return Reaction.rerun()
        return Reaction.reposition(dx, dy, dyaw)


class ScriptedKeys:
    """A key source that replays keys, one per poll, then returns None (for tests and demos).

    Args:
        keys: the keys in order; ``None`` entries are polls with no key pressed.
    """

    def __init__(self, keys: Iterable[str | None]) -> None:
        self._keys: Iterator[str | None] = iter(keys)

    def __call__(self, timeout_s: float) -> str | None:
        return next(self._keys, None)


class TerminalKeys:
    """Single key presses from the terminal without Enter (termios raw mode, POSIX).

    Use as a context manager so the terminal is restored::

        with TerminalKeys() as keys:
            mission = Mission(robot, planner, locator, KeyboardTeleop(keys))
    """

    def __init__(self, stream: Any = None) -> None:
        self._stream = stream if stream is not None else sys.stdin
        self._saved: Any = None

    def __enter__(self) -> TerminalKeys:
        import termios
        import tty

        fd = self._stream.fileno()
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        import termios

        if self._saved is not None:
            termios.tcsetattr(self._stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None

    def __call__(self, timeout_s: float) -> str | None:
        ready, _, _ = select.select([self._stream], [], [], max(0.0, timeout_s))
        if not ready:
            return None
        key = self._stream.read(1)
        return str(key) if key else None

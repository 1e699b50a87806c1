"""The trial's recorder: the Fig. 8 signals at a fixed rate, from the twin's truth.

A recorder is an observer on the simulator (:meth:`~locoharv.sim.simulator.Simulator.
add_observer`): the twin calls it every ``1 / rate_hz`` of simulated time. Like the scorer, it
may read the simulator's state; nothing that decides what the robot does reads it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from locoharv.robot.arms import ARMS, arm_joints
from locoharv.sim.fruit import FruitHandle, fruit_center_and_axis
from locoharv.sim.simulator import Simulator

__all__ = ["POSES", "TrialRecorder", "TrialRecording", "euler_zyx"]

# Recorded end-effector frames: the Spot arm's hand (the dual-arm mount), pincher, cage.
_RECORDED_SITES = {"spot_hand": "hand", "left_ee": "left_ee", "right_ee": "right_ee"}
# Every recorded pose (the end-effectors, the target fruit, the base).
POSES = (*_RECORDED_SITES, "target", "base")


def euler_zyx(R: NDArray[np.float64]) -> tuple[float, float, float]:
    """(yaw, pitch, roll) [rad] of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    return math.atan2(R[1, 0], R[0, 0]), pitch, math.atan2(R[2, 1], R[2, 2])


@dataclass
class TrialRecording:
    """Time series of one trial at a fixed rate (the report's Fig. 8).

    Attributes:
        times: simulation time of each sample, (n,) [s].
        series: named arrays, each (n, k): ``<pose>_position`` (k = 3) [m] and
            ``<pose>_euler_zyx`` (yaw, pitch, roll of R = Rz·Ry·Rx) [rad] for ``spot_hand``
            (the dual-arm mount), ``left_ee`` (pincher), ``right_ee`` (cage), ``target`` (the
            fruit's centre and body frame) and ``base`` (truth); ``<arm>_q`` joint values
            [rad]; ``end_effectors`` (pincher [m], cage finger [rad], roll [rad]).
        columns: column names per series.
        states: the mission state at each sample, (n,).
    """

    times: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]]
    columns: dict[str, tuple[str, ...]]
    states: list[str]

    def __len__(self) -> int:
        return len(self.times)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary in the layout ``experiments.recording`` writes to MCAP:
        ``t``; per pose ``{"position", "euler_zyx"}``; ``joints`` per arm (and
        ``end_effectors``); ``states``; ``columns``."""
        out: dict[str, Any] = {"t": self.times.tolist()}
        for name in POSES:
            out[name] = {
                "position": self.series[f"{name}_position"].tolist(),
                "euler_zyx": self.series[f"{name}_euler_zyx"].tolist(),
            }
        joints = {arm: self.series[f"{arm}_q"].tolist() for arm in ARMS}
        joints["end_effectors"] = self.series["end_effectors"].tolist()
        out["joints"] = joints
        out["states"] = list(self.states)
        out["columns"] = {k: list(v) for k, v in self.columns.items()}
        return out


class TrialRecorder:
    """Samples the Fig. 8 signals of ``sim`` every ``1 / rate_hz`` [s] of simulated time.

    Args:
        sim: the twin (observed, never changed).
        target: the fruit recorded as the target (:meth:`retarget` changes it).
        rate_hz: sampling rate [Hz].
    """

    def __init__(self, sim: Simulator, target: FruitHandle, rate_hz: float) -> None:
        self._sim = sim
        self._fruit = target
        self._rows: dict[str, list[list[float]]] = {}
        self._times: list[float] = []
        self._states: list[str] = []
        self.state_of: Callable[[], str] | None = None  # the mission's state, when there is one
        m = sim.model
        self._ee_qadr = [
            int(m.joint(name).qposadr[0])
            for name in ("left_pincher", "right_finger0", "right_roll")
        ]
        self._arm_qadr = {
            arm: [int(m.joint(n).qposadr[0]) for n in arm_joints(arm)] for arm in ARMS
        }
        sim.add_observer(self._sample, 1.0 / rate_hz)

    def retarget(self, target: FruitHandle) -> None:
        """Record ``target`` as the fruit from now on."""
        self._fruit = target

    def _add(self, name: str, values: Any) -> None:
        self._rows.setdefault(name, []).append([float(v) for v in values])

    def _sample(self) -> None:
        sim = self._sim
        d = sim.data
        self._times.append(sim.time)
        self._states.append(self.state_of() if self.state_of is not None else "")
        for name, site in _RECORDED_SITES.items():
            X = sim.site_pose(site)
            self._add(f"{name}_position", X[:3, 3])
            self._add(f"{name}_euler_zyx", euler_zyx(X[:3, :3]))
        centre, _ = fruit_center_and_axis(d, self._fruit)
        self._add("target_position", centre)
        self._add("target_euler_zyx", euler_zyx(d.body(self._fruit.body).xmat.reshape(3, 3)))
        X_WB = sim.body_pose("body")
        self._add("base_position", X_WB[:3, 3])
        self._add("base_euler_zyx", euler_zyx(X_WB[:3, :3]))
        for arm, adr in self._arm_qadr.items():
            self._add(f"{arm}_q", d.qpos[adr])
        self._add("end_effectors", d.qpos[self._ee_qadr])

    def recording(self) -> TrialRecording:
        """The samples so far."""
        columns: dict[str, tuple[str, ...]] = {}
        for name in POSES:
            columns[f"{name}_position"] = ("x", "y", "z")
            columns[f"{name}_euler_zyx"] = ("yaw", "pitch", "roll")
        for arm in ARMS:
            columns[f"{arm}_q"] = arm_joints(arm)
        columns["end_effectors"] = ("left_pincher", "right_finger0", "right_roll")
        series = {k: np.asarray(v, dtype=float) for k, v in self._rows.items()}
        return TrialRecording(np.asarray(self._times), series, columns, list(self._states))

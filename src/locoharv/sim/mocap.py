"""Motion capture in the lab scene: a body's pose at a fixed rate with measurement noise.

The indoor trials of the paper take the fruit's pose from a motion-capture system instead of
perception. The twin reports the world pose of a body's frame (MuJoCo ``xpos``/``xquat``, not its
centre of mass) on a fixed schedule: sample k is due at t0 + k / rate_hz, t0 being the first poll,
so the mean rate is exact even when the physics step (e.g. 2 ms) does not divide the period
(1/120 s); each sample is stamped with the simulation time of the poll that produced it.
Position noise is isotropic Gaussian; orientation noise is a Gaussian rotation vector applied in
the body frame, q_meas = q_true ⊗ exp(δ/2), δ ~ N(0, σ² I). Marker occlusion and latency are not
modelled.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np

from locoharv.errors import ConfigError
from locoharv.robot.transforms import quat_from_rotvec

__all__ = ["MocapConfig", "MocapSample", "MotionCapture"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MocapConfig:
    """Rate and noise of the motion-capture system.

    Attributes:
        rate_hz: sample rate [Hz] (issue 2: 120 Hz).
        position_noise_m: 1-σ position noise per axis [m].
        orientation_noise_rad: 1-σ orientation noise per axis (rotation vector) [rad].
    """

    rate_hz: float = 120.0
    # OptiTrack Prime 13 / PrimeX 13 specification sheet: 3D accuracy ±0.20 mm (typical), taken
    # here as the 1-σ error per axis.
    position_noise_m: float = 0.0002
    # Reasoned from the position noise: a rigid body tracked from markers about 0.1 m apart has
    # an angular error of about σ_p / 0.1 m = 2 mrad (≈ 0.11°).
    orientation_noise_rad: float = 0.002

    @property
    def period_s(self) -> float:
        """Time between samples [s]."""
        return 1.0 / self.rate_hz


@dataclass
class MocapSample:
    """One motion-capture measurement.

    Attributes:
        time: simulation time of the measurement [s].
        position: measured body-frame origin in the world, (3,) [m].
        quat: measured orientation, unit quaternion (w, x, y, z), w ≥ 0.
        body: name of the tracked body.
    """

    time: float
    position: np.ndarray
    quat: np.ndarray
    body: str


class MotionCapture:
    """Tracks one body's pose at ``config.rate_hz``.

    Args:
        model: compiled model.
        body: name of the tracked body.
        config: rate and noise.

    Raises:
        ConfigError: the body is not in the model or the rate is not positive.
    """

    def __init__(
        self, model: mujoco.MjModel, body: str, config: MocapConfig = MocapConfig()
    ) -> None:
        body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if body_id < 0:
            names = [model.body(i).name for i in range(model.nbody)]
            raise ConfigError(f"unknown body {body!r}; available: {', '.join(names)}")
        if config.rate_hz <= 0:
            raise ConfigError(f"mocap rate_hz must be positive, got {config.rate_hz}")
        self.model = model
        self.body = body
        self.config = config
        self._body_id = body_id
        self._next_due: float | None = None
        self._latest: MocapSample | None = None
        logger.debug("MotionCapture of body %r at %.1f Hz", body, config.rate_hz)

    def reset(self) -> None:
        """Forget the schedule and the latest sample (e.g. after the simulation is reset)."""
        self._next_due = None
        self._latest = None

    def poll(self, data: mujoco.MjData, rng: np.random.Generator) -> MocapSample | None:
        """A new sample if one is due at ``data.time``, else None.

        The first poll always samples; later ones sample when the simulation time has reached
        the next slot of the 1 / rate_hz grid. Polls that miss several slots give one sample
        (the system reports the latest pose, not a backlog). A clock that runs backwards
        (simulation reset) restarts the schedule.

        Args:
            data: simulation state (kinematics up to date).
            rng: generator for the measurement noise.
        """
        t = float(data.time)
        period = self.config.period_s
        # Tolerance for float round-off in accumulated step times [s].
        eps = 1e-9 * max(1.0, abs(t))
        if self._latest is not None and t < self._latest.time:
            self._next_due = None
        if self._next_due is not None and t + eps < self._next_due:
            return None
        if self._next_due is None:
            self._next_due = t + period
        else:
            missed = np.floor((t + eps - self._next_due) / period)
            self._next_due += (missed + 1.0) * period
        self._latest = self._measure(data, rng, t)
        return self._latest

    def latest(self) -> MocapSample | None:
        """The most recent sample, or None before the first poll."""
        return self._latest

    def true_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """The body's true world position (3,) [m] and quaternion (4,) (w, x, y, z)."""
        return data.xpos[self._body_id].copy(), data.xquat[self._body_id].copy()

    def _measure(self, data: mujoco.MjData, rng: np.random.Generator, t: float) -> MocapSample:
        position, quat = self.true_pose(data)
        c = self.config
        position = position + rng.normal(0.0, c.position_noise_m, 3)
        delta = quat_from_rotvec(rng.normal(0.0, c.orientation_noise_rad, 3))
        noisy = np.empty(4)
        mujoco.mju_mulQuat(noisy, quat, delta)
        noisy /= np.linalg.norm(noisy)
        if noisy[0] < 0:  # one hemisphere, so consecutive samples compare directly
            noisy = -noisy
        return MocapSample(time=t, position=position, quat=noisy, body=self.body)

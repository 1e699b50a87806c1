"""Wind as a time-varying force field on fruit and leaves.

The wind velocity at world point x and time t is a mean flow plus travelling gusts along the
wind direction d,

    v(x, t) = d · [ v̄ + Σ_k g_k sin(ω_k (t − (d·x)/c) + φ_k) ]₊ + lateral turbulence,

with gust amplitudes g_k chosen so that the peak gust speed over the mean is ``gust_speed_m_s``,
and c the gust convection speed (≈ the mean speed). Each exposed body gets the quadratic drag of
the air velocity relative to it,

    F = ½ ρ C_d A |v − ẋ| (v − ẋ),

applied at its centre of mass through ``data.xfrc_applied``. Sources: air density ρ = 1.2 kg/m³
(ISA at 20 °C); drag coefficients C_d ≈ 0.5 for a smooth ellipsoid (Hoerner, "Fluid-Dynamic
Drag", 1965) and ≈ 0.3–0.6 for foliage (Vollsinger et al., Can. J. For. Res. 35, 2005).
Orchard winds of 1–3 m/s mean with gusts to 5–6 m/s are typical at fruit height in a canopy
(Gardiner et al., Plant Biology 18, 2016, report canopy wind speeds well below open-field ones).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "AIR_DENSITY_KG_M3",
    "FOLIAGE_DRAG_COEFFICIENT",
    "WindBody",
    "WindConfig",
    "WindField",
    "drag_force",
]

AIR_DENSITY_KG_M3 = 1.2  # ISA, 20 °C, sea level
FOLIAGE_DRAG_COEFFICIENT = 0.4  # Vollsinger et al. 2005, broadleaf crowns 0.3-0.6


@dataclass(frozen=True)
class WindConfig:
    """Wind description.

    Attributes:
        enabled: apply wind at all.
        mean_speed_m_s: mean wind speed [m/s].
        gust_speed_m_s: peak gust speed added to the mean [m/s].
        direction_deg: direction the wind blows towards, in the world xy-plane [deg].
        direction_jitter_deg: random per-scene change of direction [deg].
        gust_periods_s: range of gust periods [s].
        gust_components: number of sinusoidal gust components.
        lateral_fraction: lateral turbulence as a fraction of the gusts.
    """

    enabled: bool = False
    mean_speed_m_s: float = 0.0
    gust_speed_m_s: float = 0.0
    direction_deg: float = 90.0
    direction_jitter_deg: float = 30.0
    gust_periods_s: tuple[float, float] = (1.5, 8.0)
    gust_components: int = 4
    lateral_fraction: float = 0.3

    def __post_init__(self) -> None:
        if self.mean_speed_m_s < 0 or self.gust_speed_m_s < 0:
            raise ValueError("wind speeds must be >= 0")
        if not 0 < self.gust_periods_s[0] <= self.gust_periods_s[1]:
            raise ValueError("gust_periods_s must be an increasing pair of positive periods")

    @property
    def peak_speed_m_s(self) -> float:
        """Highest wind speed this configuration can produce [m/s]."""
        return self.mean_speed_m_s + self.gust_speed_m_s * (1.0 + self.lateral_fraction)


@dataclass(frozen=True)
class WindBody:
    """A body exposed to the wind: its name, frontal area [m²] and drag coefficient."""

    body: str
    area_m2: float
    drag_coefficient: float


def drag_force(
    air_velocity: NDArray[np.float64],
    body_velocity: NDArray[np.float64],
    area_m2: NDArray[np.float64] | float,
    drag_coefficient: NDArray[np.float64] | float,
) -> NDArray[np.float64]:
    """Quadratic drag F = ½ ρ C_d A |v_rel| v_rel [N] of air moving at ``air_velocity`` [m/s]
    past a body moving at ``body_velocity`` [m/s]; both arrays ``(..., 3)``."""
    rel = np.asarray(air_velocity) - np.asarray(body_velocity)
    speed = np.linalg.norm(rel, axis=-1, keepdims=True)
    k = 0.5 * AIR_DENSITY_KG_M3 * np.asarray(drag_coefficient) * np.asarray(area_m2)
    return np.asarray(k)[..., None] * speed * rel if np.ndim(k) else k * speed * rel


class WindField:
    """A sampled wind field applied to a set of bodies of one compiled model."""

    def __init__(
        self,
        model: mujoco.MjModel,
        config: WindConfig,
        bodies: Sequence[WindBody],
        rng: np.random.Generator,
    ) -> None:
        self.config = config
        self._ids = np.array([model.body(b.body).id for b in bodies], dtype=int)
        self._area = np.array([b.area_m2 for b in bodies])
        self._cd = np.array([b.drag_coefficient for b in bodies])
        angle = np.deg2rad(config.direction_deg + rng.uniform(-1, 1) * config.direction_jitter_deg)
        self.direction = np.array([np.cos(angle), np.sin(angle), 0.0])
        self._lateral = np.array([-self.direction[1], self.direction[0], 0.0])
        n = max(config.gust_components, 1)
        lo, hi = config.gust_periods_s
        self._omega = 2.0 * np.pi / rng.uniform(lo, hi, size=n)
        self._phase = rng.uniform(0.0, 2.0 * np.pi, size=n)
        self._phase_lat = rng.uniform(0.0, 2.0 * np.pi, size=n)
        weights = rng.uniform(0.5, 1.0, size=n)
        # Σ|g_k| = gust speed: the components can line up to the configured peak, never beyond.
        self._gust = config.gust_speed_m_s * weights / weights.sum()
        self._convection = max(config.mean_speed_m_s, 1.0)
        self._roots = model.body_rootid[self._ids]

    def velocity(self, points: NDArray[np.float64], t: float) -> NDArray[np.float64]:
        """Air velocity [m/s] at world ``points`` ``(n, 3)`` [m] and time ``t`` [s]."""
        points = np.atleast_2d(points)
        if not self.config.enabled:
            return np.zeros_like(points)
        delay = points @ self.direction / self._convection  # (n,)
        arg = self._omega[None, :] * (t - delay[:, None])
        along = self.config.mean_speed_m_s + np.sin(arg + self._phase).dot(self._gust)
        across = self.config.lateral_fraction * np.sin(arg + self._phase_lat).dot(self._gust)
        return np.maximum(along, 0.0)[:, None] * self.direction + across[:, None] * self._lateral

    def apply(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Write the drag on every exposed body into ``data.xfrc_applied`` (forces only)."""
        if not self.config.enabled or len(self._ids) == 0:
            return
        ids = self._ids
        p = data.xipos[ids]
        v_air = self.velocity(p, data.time)
        # cvel is (angular, linear) velocity at the CoM of the body's kinematic tree; shift it
        # to the body's own CoM: v_p = v + ω × (p − c).
        cvel = data.cvel[ids]
        offset = p - data.subtree_com[self._roots]
        v_body = cvel[:, 3:] + np.cross(cvel[:, :3], offset)
        data.xfrc_applied[ids, :3] = drag_force(v_air, v_body, self._area, self._cd)

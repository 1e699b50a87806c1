"""Avocado fruit on a flexible peduncle, and its physical detachment.

Each fruit is two free bodies joined by breakable welds (``docs/fruit.md`` has the full model):

    parent ──[branch weld]── peduncle (n capsule segments) ──[abscission weld]── fruit

* The **peduncle** is a chain of capsules. Its root segment has a free joint welded to the parent
  at the anchor (the *branch junction*); each further segment hangs from the one above on three
  hinges (two bending, one twisting) with springs and Kelvin–Voigt damping. Hinge triples rather
  than ball joints because MuJoCo's ball-joint stiffness is isotropic, while a stem twists far
  more easily than it bends (EI/GJ ≈ 3 or more; Vogel 1992, see below).
* The **fruit** (two ellipsoids: body and neck, pear-shaped like a Hass avocado) has a free joint
  whose body origin is the *abscission point* at its top, z axis along the fruit's long axis
  towards the peduncle; it is welded there to the peduncle's last segment.

:class:`DetachmentMonitor` reads each weld's constraint wrench after every physics step, filters
it, and switches a weld off (``data.eq_active[i] = 0``) when its torsion or pull exceeds a
threshold: the abscission weld releases the fruit (a harvest, :attr:`FruitState.DETACHED`); the
branch weld tears the peduncle off the tree (damage, :attr:`FruitState.PEDUNCLE_BROKEN`). The
branch junction has the lower pull threshold, so pulling a fruit whose peduncle is not held
breaks the peduncle, not the abscission; twisting a held fruit releases it at a fraction of a
N·m, which the right arm's cage can apply.

Sources (cited by key in the comments below):
    [VOGEL92] S. Vogel, "Twist-to-bend ratios and cross-sectional shapes of petioles and stems",
        J. Exp. Bot. 43 (1992): EI/GJ of plant stems ≥ 2(1+ν) ≈ 3 for solid round sections,
        higher for anisotropic or grooved ones.
    [NIKLAS92] K. J. Niklas, "Plant Biomechanics: An Engineering Approach to Plant Form and
        Function", U. Chicago Press (1992): Young's moduli of living stems from ~10 MPa
        (turgid parenchyma) to several GPa (wood); loss tangents of living tissue ≈ 0.05–0.2.
    [HOERNER65] S. F. Hoerner, "Fluid-Dynamic Drag" (1965): sphere C_d ≈ 0.47 for 1e4 < Re < 2e5.
    [MOHSENIN86] N. N. Mohsenin, "Physical Properties of Plant and Animal Materials" (1986):
        fresh plant tissue density ≈ 950–1100 kg/m³.
    [PAPER] Liu, Zhou, Karydis, LocoHarv-3 (``shared/seed``): the left pincher holds the
        peduncle while the right rotary end-effector twists the fruit off; pulling is avoided.
    Detachment thresholds: see ``docs/fruit.md`` ("Thresholds") for the estimate and its
    literature; they are engineering estimates, not measurements on Hass pedicels.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import ConfigError
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.model import CONTYPE_FRUIT, CONTYPE_ROBOT

__all__ = [
    "DetachEvent",
    "DetachmentMonitor",
    "FruitConfig",
    "FruitHandle",
    "FruitState",
    "add_fruit",
    "fruit_center_and_axis",
]

logger = logging.getLogger(__name__)

# Fruit shape (Hass: pyriform-ovoid). The body is an ellipsoid of the full width whose polar
# semi-axis is BODY_POLAR_RATIO × width; the neck is a narrower ellipsoid reaching from the
# abscission point down into the body. With these ratios the union is a pear 'length' long.
BODY_POLAR_RATIO = 0.55  # body polar semi-axis / width: a slightly elongated base
NECK_RADIUS_RATIO = 0.6  # neck equatorial radius / body equatorial radius
NECK_LENGTH_RATIO = 0.35  # neck polar semi-axis / fruit length
# Fresh plant tissue ≈ water [MOHSENIN86]; used for the peduncle's mass [kg/m³].
PEDUNCLE_DENSITY_KG_M3 = 1000.0
# Contact friction of fruit skin and stem: the same sliding coefficient as the grip pads
# (dual_arm_constants.GRIP_FRICTION; MuJoCo uses the larger of the pair's); torsional friction is
# a length in MuJoCo, the radius of a few-millimetre contact patch on a soft pad [m]; rolling
# friction [m] is unused with condim 4.
FRUIT_FRICTION = (dac.GRIP_FRICTION, 0.005, 0.0001)
# condim 4: sliding plus torsional friction, which is what holds the fruit when the cage rolls.
FRUIT_CONDIM = 4
# Welds: time constant 5 ms (MuJoCo recommends at least two 2 ms timesteps), critically damped.
# Impedance near 1: MuJoCo's regulariser R = (1 − d)/d · Â scales with the inverse mass of the
# light peduncle segment (~0.5 g), so with the default d = 0.95 the fruit sagged ~5 mm under its
# weight; d = 0.999 cuts that to ~0.1 mm.
WELD_SOLREF = (0.005, 1.0)
WELD_SOLIMP = (0.999, 0.999, 0.001, 0.5, 2.0)
# Peduncle joints' local modes must be resolved by the explicit spring: armature is added so
# that ω·dt ≤ this for every hinge (ω = sqrt(k / armature)); symplectic Euler is stable to 2.
PEDUNCLE_MODE_OMEGA_DT = 0.5
# Armature on the root segment's free joint [kg·m²] (its translational part, 2e-5 kg, is nil).
# MuJoCo's constraint regulariser grows with the inverse inertia of the bodies involved; the
# root's own twist inertia (~3e-9 kg·m²) let every weld of the chain turn by ~0.5 rad under
# 0.4 N·m. 2e-5 kg·m², about the hinges' armature, cuts that to ~0.01 rad per N·m.
PEDUNCLE_ROOT_ARMATURE = 2e-5
# Moving mass of a fruiting shoot's tip [kg]: a cantilever's tip mass is ~0.24 of its own
# (Rayleigh); a green shoot 8 mm thick and 25 cm long [m], ~13 g at 1000 kg/m³ [MOHSENIN86],
# moves ~3 g, plus its leaves'.
SHOOT_TIP_MASS_KG = 0.005
PEDUNCLE_RGBA = (0.36, 0.42, 0.16, 1.0)  # green-brown stem
_HINGE_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))  # bend x, bend y, twist z
_HINGE_SUFFIXES = ("bx", "by", "tw")


def fruit_center_and_axis(
    data: mujoco.MjData, handle: FruitHandle
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Ground truth of a fruit: its centre (midpoint of the long axis) [m] and unit long axis
    (towards the peduncle), in the world frame; what motion capture and perception estimate."""
    body = data.body(handle.body)
    R = body.xmat.reshape(3, 3)
    axis = R[:, 2].copy()
    return body.xpos - axis * (0.5 * handle.length_m), axis


def _check_range(name: str, value: tuple[float, float], lower: float = 0.0) -> None:
    lo, hi = value
    if not lower < lo <= hi:
        raise ConfigError(f"fruit.{name}: expected {lower} < low <= high, got {list(value)}")


@dataclass(frozen=True)
class FruitConfig:
    """Fruit and peduncle model and detachment thresholds. Ranges are sampled uniformly per fruit.

    Attributes:
        mass_kg: fruit mass range [kg]; Hass avocados are 0.15–0.30 kg (issue 2).
        length_m: fruit length range along its long axis [m]; 8–12 cm (issue 2).
        width_ratio: equatorial diameter / length; Hass ≈ 0.62–0.72 (a 10 cm fruit is ~6.5–7 cm
            wide, the pear shape of the cultivar).
        peduncle_length_m: peduncle (pedicel + stalk) length range from the anchor to the
            fruit's top [m]; avocados hang some 5–15 cm below the twig.
        peduncle_segments: capsule segments in the chain (≥ 2). Each segment beyond the first adds
            3 DoF; 5 keeps a scene of 20 fruit under 500 DoF.
        peduncle_radius_m: stem radius at the fruit end and at the branch end [m]. The avocado
            pedicel thickens into a ~7 mm "button" at the fruit and the stalk is thinner higher
            up, so the stem twists little near the fruit (where the pincher holds it) and bends
            mostly near the twig (so the fruit swings).
        pedicel_length_m: the thick part: radius ``peduncle_radius_m[0]`` from the fruit up to
            this height [m], then a linear taper to ``peduncle_radius_m[1]`` at the anchor.
        youngs_modulus_pa: stem bending modulus E [Pa]; 200 MPa, between turgid parenchyma
            (~10 MPa) and green wood (GPa) [NIKLAS92], for a partly lignified stalk; gives a
            fruit that swings on its stem at about 1.5–2 Hz rather than hanging rigid.
        twist_to_bend_ratio: EI/GJ [-]; 3 = solid round isotropic incompressible section
            (2(1+ν), ν = 0.5), the lower end of plant stems [VOGEL92].
        retardation_time_s: Kelvin–Voigt retardation time t_r of the stem [s]: joint damping
            c = k·t_r; a loss tangent ω·t_r ≈ 0.1 at the ~10 rad/s swing [NIKLAS92], and
            overdamps the segments' numerical local modes (ζ = t_r / (4 dt) > 1 at dt = 2 ms).
        grasp_height_m: height of the grasp site above the fruit's top, where the pincher
            should hold the peduncle [m] (2–3 cm: clear of the cage, on the thick pedicel).
        detach_torsion_nm: abscission torsion threshold [N·m] (``docs/fruit.md``).
        detach_pull_n: abscission pull threshold [N].
        branch_break_pull_n: branch-junction pull threshold [N]; lower than the abscission's so
            that pulling an unheld fruit tears the peduncle (damage). ``inf`` for a lab cord.
        branch_break_torsion_nm: branch-junction torsion threshold [N·m]; higher than the
            abscission's, the long thin stalk above winds up instead of breaking.
        shoot_stiffness_n_m: stiffness of the fruiting shoot the peduncle hangs from, at its
            tip [N/m]; ``inf`` (the default) hangs the peduncle from the parent itself, rigid (the
            lab frame's cord). Finite: the branch junction sits on a small body that moves on
            three sprung slides (x, y, z, one stiffness: a round shoot bends alike both ways;
            along its own axis it is stiffer than modelled), preloaded so that the fruit hangs
            at its anchor at rest, and damped like the stem (c = k·t_r). A cantilever's tip
            stiffness is 3EI/L³; the orchard's value and its derivation are in
            ``docs/fruit.md`` ("The fruiting shoot").
        shoot_leaf_area_m2: area of the fruiting shoot's leaves facing the wind, which
            pushes on them at the shoot's tip with foliage drag [m²]; used with a finite
            ``shoot_stiffness_n_m`` only (0: the wind moves the fruit alone).
        filter_time_s: time constant of the first-order low-pass on the loads [s]; rejects the
            one-step impulse spikes of contacts (a 2 ms spike is attenuated ~10×).
        colour_rgba: two RGBA colours; each fruit gets a uniform random blend of them (Hass:
            dark green when mature to purple-black when ripening).
    """

    mass_kg: tuple[float, float] = (0.15, 0.30)
    length_m: tuple[float, float] = (0.08, 0.12)
    width_ratio: tuple[float, float] = (0.62, 0.72)
    peduncle_length_m: tuple[float, float] = (0.07, 0.12)
    peduncle_segments: int = 5
    peduncle_radius_m: tuple[float, float] = (0.0035, 0.002)
    pedicel_length_m: float = 0.035
    youngs_modulus_pa: float = 2.0e8
    twist_to_bend_ratio: float = 3.0
    retardation_time_s: float = 0.01
    grasp_height_m: float = dac.PEDUNCLE_GRASP_ABOVE_FRUIT_M
    detach_torsion_nm: float = 0.4
    detach_pull_n: float = 40.0
    branch_break_pull_n: float = 25.0
    branch_break_torsion_nm: float = 1.2
    shoot_stiffness_n_m: float = math.inf
    shoot_leaf_area_m2: float = 0.0
    filter_time_s: float = 0.02
    colour_rgba: tuple[tuple[float, float, float, float], tuple[float, float, float, float]] = (
        (0.17, 0.27, 0.09, 1.0),
        (0.11, 0.07, 0.09, 1.0),
    )

    def __post_init__(self) -> None:
        for name in ("mass_kg", "length_m", "width_ratio", "peduncle_length_m"):
            _check_range(name, getattr(self, name))
        if self.peduncle_segments < 2:
            raise ConfigError(
                f"fruit.peduncle_segments: expected >= 2, got {self.peduncle_segments}"
            )
        if min(self.peduncle_radius_m) <= 0:
            raise ConfigError(
                f"fruit.peduncle_radius_m: expected > 0, got {self.peduncle_radius_m}"
            )
        positive = (
            "youngs_modulus_pa",
            "twist_to_bend_ratio",
            "detach_torsion_nm",
            "detach_pull_n",
            "branch_break_pull_n",
            "branch_break_torsion_nm",
            "shoot_stiffness_n_m",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"fruit.{name}: expected > 0, got {getattr(self, name)}")
        for name in ("retardation_time_s", "filter_time_s", "shoot_leaf_area_m2"):
            if getattr(self, name) < 0:
                raise ConfigError(f"fruit.{name}: expected >= 0, got {getattr(self, name)}")
        if not 0 < self.pedicel_length_m < self.peduncle_length_m[0]:
            raise ConfigError(
                f"fruit.pedicel_length_m: expected within the shortest peduncle "
                f"(0, {self.peduncle_length_m[0]}), got {self.pedicel_length_m}"
            )
        if not 0 < self.grasp_height_m < self.peduncle_length_m[0]:
            raise ConfigError(
                f"fruit.grasp_height_m: expected within the shortest peduncle "
                f"(0, {self.peduncle_length_m[0]}), got {self.grasp_height_m}"
            )
        if len(self.colour_rgba) != 2 or any(len(c) != 4 for c in self.colour_rgba):
            raise ConfigError("fruit.colour_rgba: expected two RGBA colours")


@dataclass(frozen=True)
class FruitHandle:
    """Names of one fruit's elements in the compiled model, and its sampled parameters.

    Attributes:
        index: fruit index in the scene (the monitor's and the events' ``fruit``).
        name: fruit name; every element's name starts with it.
        body: the fruit body (free joint; origin at the abscission point).
        geoms: the fruit's own geoms (skin), without the peduncle.
        peduncle_bodies: peduncle segments from the branch down to the fruit.
        peduncle_geoms: peduncle capsules, same order.
        abscission_eq: the weld fruit–peduncle.
        branch_eq: the weld peduncle–parent.
        mass_kg: fruit mass [kg].
        length_m: fruit length [m].
        width_m: fruit equatorial diameter [m].
        peduncle_length_m: peduncle length [m].
        abscission_site: site at the fruit's top; z axis = long axis, towards the peduncle.
        grasp_site: site on the peduncle ``grasp_height_m`` above the fruit's top, z along the
            stem (up); where the pincher should close.
        grasp_body: the peduncle segment that carries ``grasp_site``.
        anchor_site: site on the parent body at the branch junction.
        rgba: the fruit's colour.
        shoot_body: the fruiting shoot's tip body, or None where the peduncle hangs from the
            parent itself (``FruitConfig.shoot_stiffness_n_m`` infinite).
    """

    index: int
    name: str
    body: str
    geoms: tuple[str, ...]
    peduncle_bodies: tuple[str, ...]
    peduncle_geoms: tuple[str, ...]
    abscission_eq: str
    branch_eq: str
    mass_kg: float
    length_m: float
    width_m: float
    peduncle_length_m: float
    abscission_site: str
    grasp_site: str
    grasp_body: str
    anchor_site: str
    rgba: tuple[float, float, float, float]
    shoot_body: str | None = None

    @property
    def frontal_area_m2(self) -> float:
        """Area of the fruit's side silhouette, π/4 · width · length [m²] (for horizontal wind;
        the ellipse bounding the pear, so slightly conservative)."""
        return math.pi * 0.25 * self.width_m * self.length_m


class FruitState(enum.Enum):
    """Where a fruit stands: on the tree, harvested, or torn off with its peduncle (damage)."""

    ATTACHED = "attached"
    DETACHED = "detached"
    PEDUNCLE_BROKEN = "peduncle_broken"


@dataclass(frozen=True)
class DetachEvent:
    """A weld broke.

    Attributes:
        fruit: the fruit's index.
        time: simulation time [s].
        kind: ``DETACHED`` (abscission released) or ``PEDUNCLE_BROKEN`` (branch junction).
        torsion_nm: filtered torsion at the weld that broke [N·m].
        pull_n: filtered pull (tension) at the weld that broke [N].
    """

    fruit: int
    time: float
    kind: FruitState
    torsion_nm: float
    pull_n: float


# --- building ------------------------------------------------------------------------------


def _angle(spec: mujoco.MjSpec, value: float) -> float:
    return math.radians(value) if spec.compiler.degree else value


def _local_quat(spec: mujoco.MjSpec, body: mujoco.MjsBody) -> NDArray[np.float64]:
    """A body's orientation relative to its parent, whichever way the spec gives it."""
    alt = body.alt
    q = np.zeros(4)
    kind = alt.type
    if kind == mujoco.mjtOrientation.mjORIENTATION_QUAT:
        q[:] = body.quat
    elif kind == mujoco.mjtOrientation.mjORIENTATION_EULER:
        seq = "".join(spec.compiler.eulerseq[i] for i in range(len(spec.compiler.eulerseq)))
        euler = np.array([_angle(spec, a) for a in alt.euler])
        mujoco.mju_euler2Quat(q, euler, seq)
    elif kind == mujoco.mjtOrientation.mjORIENTATION_AXISANGLE:
        axis = np.array(alt.axisangle[:3], dtype=float)
        mujoco.mju_axisAngle2Quat(q, axis / np.linalg.norm(axis), _angle(spec, alt.axisangle[3]))
    elif kind == mujoco.mjtOrientation.mjORIENTATION_ZAXIS:
        z = np.array(alt.zaxis, dtype=float)
        mujoco.mju_quatZ2Vec(q, z / np.linalg.norm(z))
    else:  # xyaxes
        x = np.array(alt.xyaxes[:3], dtype=float)
        y = np.array(alt.xyaxes[3:], dtype=float)
        x /= np.linalg.norm(x)
        y -= x * (x @ y)
        y /= np.linalg.norm(y)
        mujoco.mju_mat2Quat(q, np.column_stack([x, y, np.cross(x, y)]).ravel())
    return q / np.linalg.norm(q)


def _world_pose(
    spec: mujoco.MjSpec, body: mujoco.MjsBody
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pose (position [m], quaternion) of ``body`` in the world at the spec's reference pose.

    Free joints must sit in top-level bodies, so the peduncle and fruit are children of the
    world placed at the parent's world pose. Bodies inside frames are not supported.
    """
    chain = []
    b = body
    while b.name != "world":
        if b.frame is not None:
            raise ConfigError(f"fruit parent {body.name!r}: bodies inside frames are not supported")
        chain.append(b)
        b = b.parent
    pos = np.zeros(3)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    for b in reversed(chain):
        offset = np.zeros(3)
        mujoco.mju_rotVecQuat(offset, np.asarray(b.pos, dtype=float), quat)
        pos = pos + offset
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, quat, _local_quat(spec, b))
        quat = q
    return pos, quat


@dataclass(frozen=True)
class _Sample:
    mass: float
    length: float
    width: float
    peduncle_length: float
    rgba: tuple[float, float, float, float]


def _sample(config: FruitConfig, rng: np.random.Generator) -> _Sample:
    # Fixed draw order: reproducible for a seed, and independent of the other fields' values.
    mass, length, ratio, ped, blend = rng.uniform(
        [
            config.mass_kg[0],
            config.length_m[0],
            config.width_ratio[0],
            config.peduncle_length_m[0],
            0.0,
        ],
        [
            config.mass_kg[1],
            config.length_m[1],
            config.width_ratio[1],
            config.peduncle_length_m[1],
            1.0,
        ],
    )
    c0, c1 = (np.asarray(c, dtype=float) for c in config.colour_rgba)
    rgba = tuple(float(v) for v in (1.0 - blend) * c0 + blend * c1)
    return _Sample(
        float(mass),
        float(length),
        float(length * ratio),
        float(ped),
        (rgba[0], rgba[1], rgba[2], rgba[3]),
    )


def _ellipsoid_volume(a: float, c: float) -> float:
    return 4.0 / 3.0 * math.pi * a * a * c


def _add_fruit_body(
    spec: mujoco.MjSpec, name: str, pos: NDArray[np.float64], s: _Sample
) -> tuple[str, ...]:
    """The fruit: origin at the abscission point, z up (towards the peduncle), geoms below."""
    body = spec.worldbody.add_body(name=name, pos=pos.tolist())
    body.add_freejoint(name=f"{name}_free")
    r_body = 0.5 * s.width
    c_body = BODY_POLAR_RATIO * s.width
    r_neck = NECK_RADIUS_RATIO * r_body
    c_neck = NECK_LENGTH_RATIO * s.length
    parts = (
        (f"{name}_skin", r_body, c_body, -(s.length - c_body)),
        (f"{name}_neck", r_neck, c_neck, -c_neck),
    )
    volumes = [_ellipsoid_volume(r, c) for _, r, c, _ in parts]
    for (geom, r, c, z), vol in zip(parts, volumes, strict=True):
        # The overlap is counted twice: the mass split is by volume, the total is exact.
        body.add_geom(
            name=geom,
            type=mujoco.mjtGeom.mjGEOM_ELLIPSOID,
            size=[r, r, c],
            pos=[0.0, 0.0, z],
            mass=s.mass * vol / sum(volumes),
            rgba=list(s.rgba),
            contype=CONTYPE_FRUIT,
            conaffinity=CONTYPE_ROBOT,
            condim=FRUIT_CONDIM,
            friction=list(FRUIT_FRICTION),
        )
    body.add_site(name=f"{name}_abscission", size=[0.004, 0, 0], rgba=[1, 1, 0, 0])
    return tuple(p[0] for p in parts)


def _add_shoot(
    parent: mujoco.MjsBody,
    name: str,
    anchor_local: NDArray[np.float64],
    quat: NDArray[np.float64],
    config: FruitConfig,
    timestep: float,
) -> mujoco.MjsJoint:
    """The fruiting shoot's tip: a world-aligned body at the anchor on three sprung slides,
    carrying the anchor site; returns the vertical slide (its preload is set by the caller)."""
    k = config.shoot_stiffness_n_m
    tip = parent.add_body(name=f"{name}_shoot", pos=anchor_local.tolist(), quat=quat.tolist())
    tip.mass = SHOOT_TIP_MASS_KG
    tip.inertia = [1e-7, 1e-7, 1e-7]
    tip.explicitinertial = True
    joints = [
        _viscoelastic_joint(
            tip, f"{name}_shoot_{suffix}", mujoco.mjtJoint.mjJNT_SLIDE, axis, k, config, timestep
        )
        for axis, suffix in zip(_HINGE_AXES, ("x", "y", "z"), strict=True)
    ]
    tip.add_site(name=f"{name}_anchor", size=[0.003, 0, 0], rgba=[1, 1, 0, 0])
    return joints[2]


def _viscoelastic_joint(
    body: mujoco.MjsBody,
    name: str,
    kind: mujoco.mjtJoint,
    axis: Sequence[float],
    stiffness: float,
    config: FruitConfig,
    timestep: float,
) -> mujoco.MjsJoint:
    """A sprung joint of living tissue: Kelvin–Voigt damping c = k·t_r, and the armature that
    keeps its local mode stable at ``timestep``."""
    return body.add_joint(
        name=name,
        type=kind,
        axis=list(axis),
        stiffness=stiffness,
        damping=stiffness * config.retardation_time_s,
        armature=_armature(stiffness, timestep),
    )


def _armature(stiffness: float, timestep: float) -> float:
    """Joint armature [kg·m² for a hinge, kg for a slide] that keeps the joint's local mode at
    ω·dt ≤ PEDUNCLE_MODE_OMEGA_DT."""
    return stiffness * (timestep / PEDUNCLE_MODE_OMEGA_DT) ** 2


def add_fruit(
    spec: mujoco.MjSpec,
    parent: mujoco.MjsBody,
    anchor_pos: ArrayLike,
    config: FruitConfig,
    rng: np.random.Generator,
    name: str,
    index: int,
) -> FruitHandle:
    """Hang a fruit from ``parent`` (a branch or frame body; ``anchor_pos`` in that body's frame
    [m]) on its peduncle, straight down (world −z) and at rest, so the welds hold at t = 0.

    The bending and twisting stiffness of the hinge between segments i and i+1 are those of the
    stem's length l = L/n around it, k_b = E·I(r)/l and k_t = k_b / (EI/GJ), with
    I = π r⁴ / 4 and r the tapered radius at the joint. Armature is added so that each hinge's
    local mode is stable at the spec's timestep (set ``spec.option.timestep`` first).

    Args:
        spec: the scene's spec (timestep already set).
        parent: the body the peduncle hangs from (static or mocap; its reference pose is used).
        anchor_pos: branch junction in the parent's frame [m], shape ``(3,)``.
        config: fruit model and thresholds.
        rng: the scene's random generator (mass, size, peduncle length and colour are drawn).
        name: fruit name, unique in the spec; element names start with it.
        index: fruit index in the scene.

    Returns:
        The names and sampled parameters of the new fruit.
    """
    s = _sample(config, rng)
    anchor_local = np.asarray(anchor_pos, dtype=float).reshape(3)
    parent_pos, parent_quat = _world_pose(spec, parent)
    anchor_world = np.zeros(3)
    mujoco.mju_rotVecQuat(anchor_world, anchor_local, parent_quat)
    anchor_world += parent_pos
    # The anchor site's frame is world-aligned, like the peduncle's root segment at rest.
    inv = np.zeros(4)
    mujoco.mju_negQuat(inv, parent_quat)
    dt = spec.option.timestep
    shoot_z: mujoco.MjsJoint | None = None
    if math.isfinite(config.shoot_stiffness_n_m):
        shoot_z = _add_shoot(parent, name, anchor_local, inv, config, dt)
    else:
        parent.add_site(
            name=f"{name}_anchor",
            pos=anchor_local.tolist(),
            quat=inv.tolist(),
            size=[0.003, 0, 0],
            rgba=[1, 1, 0, 0],
        )

    n = config.peduncle_segments
    seg = s.peduncle_length / n
    r_fruit, r_branch = config.peduncle_radius_m

    def radius(height: float) -> float:  # stem radius at ``height`` above the fruit's top [m]
        taper = (height - config.pedicel_length_m) / (s.peduncle_length - config.pedicel_length_m)
        return r_fruit + (r_branch - r_fruit) * min(max(taper, 0.0), 1.0)

    bodies: list[str] = []
    geoms: list[str] = []
    body = spec.worldbody.add_body(name=f"{name}_peduncle0", pos=anchor_world.tolist())
    body.add_freejoint(name=f"{name}_peduncle0_free").armature = PEDUNCLE_ROOT_ARMATURE
    body.add_site(name=f"{name}_peduncle_top", size=[0.003, 0, 0], rgba=[1, 1, 0, 0])
    grasp_segment = min(n - 1, int((s.peduncle_length - config.grasp_height_m) // seg))
    grasp_body = ""
    stem_mass = 0.0  # [kg]
    for k in range(n):
        if k > 0:
            body = body.add_body(name=f"{name}_peduncle{k}", pos=[0.0, 0.0, -seg])
            r = radius(s.peduncle_length - k * seg)
            k_bend = config.youngs_modulus_pa * math.pi * r**4 / 4.0 / seg
            for axis, suffix in zip(_HINGE_AXES, _HINGE_SUFFIXES, strict=True):
                stiff = k_bend / config.twist_to_bend_ratio if suffix == "tw" else k_bend
                _viscoelastic_joint(
                    body,
                    f"{name}_peduncle{k}_{suffix}",
                    mujoco.mjtJoint.mjJNT_HINGE,
                    axis,
                    stiff,
                    config,
                    dt,
                )
        top = s.peduncle_length - k * seg  # height of this segment's top above the fruit [m]
        r_mid = radius(top - 0.5 * seg)
        stem_mass += PEDUNCLE_DENSITY_KG_M3 * math.pi * r_mid**2 * (seg + 4.0 / 3.0 * r_mid)
        geom = f"{name}_peduncle{k}"
        body.add_geom(
            name=geom,
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[r_mid, 0, 0],
            fromto=[0.0, 0.0, 0.0, 0.0, 0.0, -seg],
            density=PEDUNCLE_DENSITY_KG_M3,
            rgba=list(PEDUNCLE_RGBA),
            contype=CONTYPE_FRUIT,
            conaffinity=CONTYPE_ROBOT,
            condim=FRUIT_CONDIM,
            friction=list(FRUIT_FRICTION),
        )
        bodies.append(body.name)
        geoms.append(geom)
        if k == grasp_segment:
            body.add_site(
                name=f"{name}_grasp",
                pos=[0.0, 0.0, config.grasp_height_m - top],
                size=[0.004, 0, 0],
                rgba=[0, 1, 1, 0],
            )
            grasp_body = body.name
    body.add_site(
        name=f"{name}_peduncle_tip", pos=[0.0, 0.0, -seg], size=[0.003, 0, 0], rgba=[1, 1, 0, 0]
    )

    fruit_pos = anchor_world - np.array([0.0, 0.0, s.peduncle_length])
    fruit_geoms = _add_fruit_body(spec, name, fruit_pos, s)
    if shoot_z is not None:
        # Preload: at q = 0 the spring carries the shoot tip, the stem and the fruit.
        weight = -spec.option.gravity[2] * (SHOOT_TIP_MASS_KG + stem_mass + s.mass)
        shoot_z.springref = weight / config.shoot_stiffness_n_m

    # Site welds: the constraint is that the two site frames coincide, and they do at rest.
    for eq, site1, site2 in (
        (f"{name}_abscission", f"{name}_abscission", f"{name}_peduncle_tip"),
        (f"{name}_branch", f"{name}_peduncle_top", f"{name}_anchor"),
    ):
        spec.add_equality(
            name=eq,
            type=mujoco.mjtEq.mjEQ_WELD,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            name1=site1,
            name2=site2,
            solref=list(WELD_SOLREF),
            solimp=list(WELD_SOLIMP),
        )
    return FruitHandle(
        index=index,
        name=name,
        body=name,
        geoms=fruit_geoms,
        peduncle_bodies=tuple(bodies),
        peduncle_geoms=tuple(geoms),
        abscission_eq=f"{name}_abscission",
        branch_eq=f"{name}_branch",
        mass_kg=s.mass,
        length_m=s.length,
        width_m=s.width,
        peduncle_length_m=s.peduncle_length,
        abscission_site=f"{name}_abscission",
        grasp_site=f"{name}_grasp",
        grasp_body=grasp_body,
        anchor_site=f"{name}_anchor",
        rgba=s.rgba,
        shoot_body=None if shoot_z is None else f"{name}_shoot",
    )


# --- detachment ----------------------------------------------------------------------------


def _free_dofadr(model: mujoco.MjModel, body: str) -> int:
    bid = model.body(body).id
    jnt = model.body_jntadr[bid]
    if model.body_jntnum[bid] < 1 or model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
        raise ConfigError(f"body {body!r} has no free joint; was it built by add_fruit?")
    return int(model.jnt_dofadr[jnt])


class DetachmentMonitor:
    """Breaks the fruits' welds when their filtered loads exceed the thresholds.

    For each weld, the constraint force rows ``efc_force`` of that weld are mapped to generalized
    forces with ``mj_mulJacTVec``; on the free joint of the body below the weld (the fruit for the
    abscission, the peduncle's root for the branch junction) they are the force (world frame)
    and torque (body frame, about the body origin = the weld point) the weld applies. With z the
    body's axis (towards the parent): torsion = τ_z, pull = F · z (tension > 0). Both pass a
    first-order low-pass of time constant ``filter_time_s``,
    y ← y + α (x − y), α = Δt / (τ + Δt), and a weld breaks when |torsion| or pull exceeds its
    threshold. If both welds of a fruit exceed theirs in the same step, the one with the larger
    load/threshold ratio breaks.

    Call :meth:`update` after every ``mj_step``: the efc arrays then hold the forces of the
    step just taken and the weld switched off takes effect from the next step. A fruit that has
    detached or lost its peduncle is no longer monitored.
    """

    def __init__(
        self, model: mujoco.MjModel, fruits: Sequence[FruitHandle], config: FruitConfig
    ) -> None:
        self._model = model
        self._config = config
        self._fruits = tuple(fruits)
        self._slot = {f.index: i for i, f in enumerate(self._fruits)}
        n = len(self._fruits)
        # Rows: 0 = abscission (fruit free joint), 1 = branch (peduncle root free joint).
        self._eq = np.array(
            [
                [model.equality(f.abscission_eq).id for f in self._fruits],
                [model.equality(f.branch_eq).id for f in self._fruits],
            ],
            dtype=np.int64,
        ).reshape(2, n)
        self._bodies = np.array(
            [
                [model.body(f.body).id for f in self._fruits],
                [model.body(f.peduncle_bodies[0]).id for f in self._fruits],
            ],
            dtype=np.int64,
        ).reshape(2, n)
        dof = np.array(
            [
                [_free_dofadr(model, f.body) for f in self._fruits],
                [_free_dofadr(model, f.peduncle_bodies[0]) for f in self._fruits],
            ],
            dtype=np.int64,
        ).reshape(2, n)
        self._force_dofs = dof[:, :, None] + np.arange(3)  # (2, n, 3)
        self._twist_dof = dof + 5  # body-frame z torque  # (2, n)
        # Which weld (0 abscission, 1 branch) an equality id belongs to, or -1.
        self._kind_of_eq = np.full(model.neq, -1, dtype=np.int64)
        self._kind_of_eq[self._eq[0]] = 0
        self._kind_of_eq[self._eq[1]] = 1
        self._torsion_limit = np.array(
            [[config.detach_torsion_nm], [config.branch_break_torsion_nm]]
        )
        self._pull_limit = np.array([[config.detach_pull_n], [config.branch_break_pull_n]])
        self._res = np.zeros(model.nv)
        self._torsion = np.zeros((2, n))
        self._pull = np.zeros((2, n))
        self._peak_torsion = np.zeros((2, n))
        self._peak_pull = np.zeros((2, n))
        self._state = [FruitState.ATTACHED] * n
        self._watch = np.ones(n, dtype=bool)
        self._last_time: float | None = None

    def reset(self, data: mujoco.MjData) -> None:
        """Forget loads and states, and switch every fruit's welds back on.

        Call after ``mj_resetData`` (or a keyframe reset): re-activating a weld with the
        fruit away from its peduncle would pull it back violently.
        """
        data.eq_active[self._eq.ravel()] = 1
        for arr in (self._torsion, self._pull, self._peak_torsion, self._peak_pull):
            arr[:] = 0.0
        self._state = [FruitState.ATTACHED] * len(self._fruits)
        self._watch[:] = True
        self._last_time = None

    def _weld_loads(self, data: mujoco.MjData) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Raw (torsion [N·m], pull [N]) per weld kind and fruit, each ``(2, n)``."""
        torsion = np.zeros_like(self._torsion)
        pull = np.zeros_like(self._pull)
        ne, nefc = data.ne, data.nefc
        if ne == 0:
            return torsion, pull
        # Equality rows come first in the efc arrays.
        kind = self._kind_of_eq[data.efc_id[:ne]]
        force = data.efc_force[:ne]
        vec = np.zeros(nefc)
        for k in (0, 1):
            rows = kind == k
            if not rows.any():
                continue
            vec[:ne] = np.where(rows, force, 0.0)
            mujoco.mj_mulJacTVec(self._model, data, self._res, vec)
            f = self._res[self._force_dofs[k]]  # (n, 3), world frame
            axis = data.xmat[self._bodies[k]][:, 2::3]  # body z axes in the world  # (n, 3)
            pull[k] = np.einsum("ij,ij->i", f, axis)
            torsion[k] = self._res[self._twist_dof[k]]
        return torsion, pull

    def update(self, data: mujoco.MjData) -> list[DetachEvent]:
        """Filter the welds' loads and break the welds over threshold.

        Args:
            data: the simulation data, just after ``mj_step``.

        Returns:
            The welds broken in this call (usually none).
        """
        dt = self._model.opt.timestep if self._last_time is None else data.time - self._last_time
        self._last_time = data.time
        if not self._watch.any():
            return []
        torsion, pull = self._weld_loads(data)
        tau = self._config.filter_time_s
        alpha = 1.0 if tau <= 0 else max(dt, 0.0) / (tau + max(dt, 0.0))
        self._torsion += alpha * (torsion - self._torsion)
        self._pull += alpha * (pull - self._pull)
        watch = self._watch
        abs_torsion = np.abs(self._torsion)
        self._peak_torsion[:, watch] = np.maximum(
            self._peak_torsion[:, watch], abs_torsion[:, watch]
        )
        self._peak_pull[:, watch] = np.maximum(self._peak_pull[:, watch], self._pull[:, watch])
        ratio = np.maximum(abs_torsion / self._torsion_limit, self._pull / self._pull_limit)
        broken = (ratio.max(axis=0) >= 1.0) & watch
        events: list[DetachEvent] = []
        for i in np.flatnonzero(broken):
            k = int(np.argmax(ratio[:, i]))  # 0 abscission, 1 branch; ties go to the abscission
            kind = FruitState.DETACHED if k == 0 else FruitState.PEDUNCLE_BROKEN
            data.eq_active[self._eq[k, i]] = 0
            self._watch[i] = False
            self._state[i] = kind
            event = DetachEvent(
                fruit=self._fruits[i].index,
                time=float(data.time),
                kind=kind,
                torsion_nm=float(abs_torsion[k, i]),
                pull_n=float(self._pull[k, i]),
            )
            logger.info(
                "fruit %d %s at t=%.3f s (torsion %.3f N·m, pull %.1f N)",
                event.fruit,
                kind.value,
                event.time,
                event.torsion_nm,
                event.pull_n,
            )
            events.append(event)
        return events

    def state(self, fruit: int) -> FruitState:
        """State of fruit with index ``fruit``."""
        return self._state[self._slot[fruit]]

    def loads(self, fruit: int) -> tuple[float, float]:
        """Filtered (torsion [N·m], pull [N]) at the fruit's abscission now."""
        i = self._slot[fruit]
        return float(abs(self._torsion[0, i])), float(self._pull[0, i])

    def branch_loads(self, fruit: int) -> tuple[float, float]:
        """Filtered (torsion [N·m], pull [N]) at the fruit's branch junction now."""
        i = self._slot[fruit]
        return float(abs(self._torsion[1, i])), float(self._pull[1, i])

    def peak_loads(self, fruit: int) -> tuple[float, float]:
        """Highest filtered (torsion [N·m], pull [N]) at the abscission since the last reset."""
        i = self._slot[fruit]
        return float(self._peak_torsion[0, i]), float(self._peak_pull[0, i])

    def peak_branch_loads(self, fruit: int) -> tuple[float, float]:
        """Highest filtered (torsion [N·m], pull [N]) at the branch junction since the reset."""
        i = self._slot[fruit]
        return float(self._peak_torsion[1, i]), float(self._peak_pull[1, i])

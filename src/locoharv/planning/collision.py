"""Collision checking over the twin: the role MoveIt's checker plays in the paper.

:class:`CollisionChecker` answers "is this configuration collision-free?" for the three arms of
LocoHarv-3 against themselves, Spot's body and the environment of a compiled MuJoCo model (the
world's model, robot included), and optionally against a 3D occupancy map (for NBV):

* **Contacts.** The checker owns a copy of the model and an ``MjData``. A check writes the arm
  joints into ``qpos``, runs ``mj_kinematics`` and ``mj_collision`` and scans ``data.contact``:
  a contact is a collision when one of its bodies belongs to the robot (the subtree rooted at
  ``body``), its signed distance is below ``margin_m`` (penetration for ``margin_m = 0``), and the
  allowed-collision matrix (:class:`AllowedCollisions`) does not list its body pair. Contacts
  among non-robot bodies (fruit on a branch) are ignored. MuJoCo's own filters already drop
  parent-child pairs and bodies welded together; the contype/conaffinity bits of
  ``robot/model.py`` drop pairs that never matter (fruit vs tree, leaves).
* **Environment culling.** The environment does not move during checks (:meth:`set_state` fixes
  it), so after each state change the checker switches off, in its private model copy, every
  environment geom whose bounding sphere lies beyond the robot's reach: a bound, over every
  configuration, of how far any robot geom can be from the robot's root body (the sum along its
  kinematic chain of body offsets, twice any joint anchor offset, the geom's offset and bounding
  radius), measured to each environment geom's bounding box. Planes and height fields are
  always kept. This is exact (it never hides a contact)
  and cuts ``mj_collision``'s broad phase to the neighbourhood of the robot.
* **Occupancy.** Each robot link geom (the base excluded: it stands on the ground the map holds)
  is represented by probe points: a lattice of spacing equal to the map's resolution v, fixed in
  the geom frame, of every point within v/2 of the geom (so a capsule of radius r becomes the
  union of spheres of radius r + v/2 along its axis, sampled at the voxel pitch), plus the geom
  centre. A configuration collides with the map when ``occupancy.occupied`` reports any probe.
  This is an approximation at the map's resolution: an occupied voxel that only grazes a link
  (overlapping it by less than about half a voxel) can be missed, which is the resolution the
  map itself has. Grasp targets (fruit, peduncle) are in the map as well, so the occupancy check
  is for NBV and approach motions, not for the grasp itself.

Joint limits are not checked here: the IK and the planners' state spaces enforce them.

Known limitation of the contact test (MuJoCo 4.0.1): the analytic capsule-box collider reports
no contact while a capsule's axis passes through a *thin* box (a few millimetres) at an oblique
angle, so a single deeply embedded state can pass. Motion edges still fail, because the states
where the capsule meets the box's faces are shallow and detected; :meth:`check_motion`'s 1°
steps land on them as long as a link moves less than its radius plus the box's half-thickness
per step (``tests/planning/test_collision.py`` crosses a 2 mm wall at five angles). Joint
steps of 1° move the hand, 1.4 m from the shoulder, by up to about 25 mm, so paths that must
not touch thin plates near the hand are better re-checked at a finer step.

A check on the lab and orchard worlds takes a few tens of microseconds
(``experiments.bench_planning_parts.benchmark_collision``; numbers in the README's benchmark
table).
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Protocol, runtime_checkable

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import CollisionError, UnknownNameError
from locoharv.robot.arms import ARMS

__all__ = [
    "CAGE_BODIES",
    "PINCHER_BODIES",
    "ROBOT_ROOT_BODY",
    "AllowedCollisions",
    "CollisionChecker",
    "OccupancyQuery",
]

_log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

# Body names of LocoHarv-3 (robot/model.py).
ROBOT_ROOT_BODY = "body"
# The pincher: its two jaws are their own bodies on the last left link.
PINCHER_BODIES: tuple[str, ...] = ("left_arm_link4", "left_jaw", "left_jaw_b")
# The rotary end-effector: the ring and its three fingers (not the bracket on right_arm_link3,
# which should never touch the fruit).
CAGE_BODIES: tuple[str, ...] = ("right_ring", "right_finger0", "right_finger1", "right_finger2")
# Pairs that touch by design (MuJoCo already filters parent-child pairs):
# - Spot's forearm folds onto the humerus at stow: for el0 above about 3.0 rad (upper limit
#   π) the humerus and forearm capsules (radii 45 + 40 mm, axes 75 mm apart when folded) overlap
#   where the real links nest; the el0 limit is what keeps them apart, and no other joint moves
#   the forearm's capsule relative to the humerus (el1 rolls about the forearm's own axis).
# - The legs stand on the ground, which (floor, terrain, rocks) belongs to the world body.
# - The pincher's two jaws close onto each other (on a thin stem their pads come within the
#   planner's clearance of each other).
# Mount and small-arm links do not touch in any configuration (20 000 random samples).
_BY_DESIGN: tuple[tuple[str, str], ...] = (
    ("arm_link_sh1", "arm_link_el1"),
    (ROBOT_ROOT_BODY, "world"),
    ("left_jaw", "left_jaw_b"),
)
OCCUPANCY_NAME = "occupancy"  # the "body" an occupancy hit is reported against

_UNBOUNDED_JOINTS = (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_SLIDE)
_INFINITE_GEOMS = (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_HFIELD)


def _pair(a: str, b: str) -> frozenset[str]:
    return frozenset((a, b))


@dataclass(frozen=True)
class AllowedCollisions:
    """The allowed-collision matrix (ACM) as data: body-name pairs that may touch.

    Attributes:
        pairs: unordered body-name pairs whose contacts are not collisions.
    """

    pairs: frozenset[frozenset[str]] = field(default_factory=frozenset)

    def allow(self, a: str, b: str) -> AllowedCollisions:
        """A copy that also allows bodies ``a`` and ``b`` to touch."""
        return AllowedCollisions(self.pairs | {_pair(a, b)})

    def allow_all(self, group_a: Iterable[str], group_b: Iterable[str]) -> AllowedCollisions:
        """A copy that also allows every body of ``group_a`` to touch every body of ``group_b``."""
        group_b = tuple(group_b)
        return AllowedCollisions(self.pairs | {_pair(a, b) for a in group_a for b in group_b})

    def allows(self, a: str, b: str) -> bool:
        """Whether bodies ``a`` and ``b`` may touch."""
        return _pair(a, b) in self.pairs

    def bodies(self) -> frozenset[str]:
        """Every body name the matrix mentions."""
        return frozenset().union(*self.pairs) if self.pairs else frozenset()

    @classmethod
    def default(cls, model: mujoco.MjModel | None = None) -> AllowedCollisions:
        """The pairs that touch by design (see ``_BY_DESIGN``), restricted to ``model``'s bodies.

        Args:
            model: a compiled model; pairs naming a body it lacks are left out. ``None``: all.
        """
        names = None if model is None else {model.body(i).name for i in range(model.nbody)}
        return cls(
            frozenset(_pair(a, b) for a, b in _BY_DESIGN if names is None or {a, b} <= names)
        )

    def grasping(
        self,
        pincher_bodies: Iterable[str],
        peduncle_bodies: Iterable[str],
        cage_bodies: Iterable[str],
        fruit_bodies: Iterable[str],
    ) -> AllowedCollisions:
        """A copy that allows the grasp contacts: pincher with peduncle, cage with fruit.

        Args:
            pincher_bodies: the left pincher's bodies (:data:`PINCHER_BODIES` on the twin).
            peduncle_bodies: the held fruit's peduncle segments (``FruitHandle.peduncle_bodies``).
            cage_bodies: the right rotary end-effector's bodies (:data:`CAGE_BODIES`).
            fruit_bodies: the held fruit's body (``FruitHandle.body``); a fruit's peduncle may be
                passed too when the cage is allowed to brush it.
        """
        return self.allow_all(pincher_bodies, peduncle_bodies).allow_all(cage_bodies, fruit_bodies)


@runtime_checkable
class OccupancyQuery(Protocol):
    """What planning needs of a 3D occupancy map (``mapping/`` implements it).

    Attributes:
        resolution_m: voxel edge length [m].
    """

    resolution_m: float

    def occupied(self, points_W: np.ndarray) -> np.ndarray:
        """Occupancy of the voxels holding ``points_W`` (n, 3) world points [m] -> (n,) bool."""
        ...


def _subtree_mask(model: mujoco.MjModel, root: int) -> NDArray[np.bool_]:
    """Bodies in the subtree rooted at ``root``, shape ``(nbody,)``."""
    mask = np.zeros(model.nbody, dtype=bool)
    mask[root] = True
    for b in range(root + 1, model.nbody):  # MuJoCo orders bodies parents first
        mask[b] = mask[model.body_parentid[b]]
    return mask


def _reach_bound(model: mujoco.MjModel, root: int, robot: NDArray[np.bool_]) -> float:
    """Largest distance any robot geom can reach from the root body's origin [m], or ``inf``.

    Over every configuration: each body's origin is at most ``|body_pos|`` from its parent's
    plus ``2|jnt_pos|`` for each hinge or ball joint (rotation about an anchor off the origin);
    a geom adds its offset and bounding radius. Slide and free joints make it unbounded.
    """
    reach = np.zeros(model.nbody)
    for b in range(root + 1, model.nbody):
        if not robot[b]:
            continue
        extra = 0.0
        for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            if model.jnt_type[j] in _UNBOUNDED_JOINTS:
                return math.inf
            extra += 2.0 * float(np.linalg.norm(model.jnt_pos[j]))
        parent = model.body_parentid[b]
        reach[b] = reach[parent] + float(np.linalg.norm(model.body_pos[b])) + extra
    geoms = np.flatnonzero(robot[model.geom_bodyid])
    if geoms.size == 0:
        return 0.0
    bound = (
        reach[model.geom_bodyid[geoms]]
        + np.linalg.norm(model.geom_pos[geoms], axis=1)
        + model.geom_rbound[geoms]
    )
    return float(bound.max())


def _geom_distance(kind: int, size: FloatArray, rbound: float, p: FloatArray) -> FloatArray:
    """Distance [m] from points ``p`` (n, 3) in the geom frame to the geom (0 inside)."""
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        d = np.linalg.norm(p, axis=1) - size[0]
    elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        z = np.clip(p[:, 2], -size[1], size[1])
        d = np.linalg.norm(p - np.c_[np.zeros_like(z), np.zeros_like(z), z], axis=1) - size[0]
    elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        dr = np.maximum(np.linalg.norm(p[:, :2], axis=1) - size[0], 0.0)
        dz = np.maximum(np.abs(p[:, 2]) - size[1], 0.0)
        d = np.hypot(dr, dz)
    elif kind == mujoco.mjtGeom.mjGEOM_BOX:
        d = np.linalg.norm(np.maximum(np.abs(p) - size, 0.0), axis=1)
    else:  # ellipsoids, meshes, ...: the bounding sphere
        d = np.linalg.norm(p, axis=1) - rbound
    return np.maximum(d, 0.0)


def _probe_points(model: mujoco.MjModel, geom: int, spacing: float) -> FloatArray:
    """Occupancy probes of ``geom`` in its body frame [m], shape ``(k, 3)``.

    A lattice of pitch ``spacing`` fixed in the geom frame, of the points within ``spacing / 2``
    of the geom, plus the geom's centre.
    """
    inflate = 0.5 * spacing
    kind = int(model.geom_type[geom])
    size = np.asarray(model.geom_size[geom], dtype=float)
    rbound = float(model.geom_rbound[geom])
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        half = np.full(3, size[0])
    elif kind in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
        cap = size[0] if kind == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
        half = np.array([size[0], size[0], size[1] + cap])
    elif kind == mujoco.mjtGeom.mjGEOM_BOX:
        half = size.copy()
    else:
        half = np.full(3, rbound)
    half = half + inflate
    axes = [
        np.arange(-math.floor(h / spacing), math.floor(h / spacing) + 1) * spacing for h in half
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    keep = _geom_distance(kind, size, rbound, grid) <= inflate + 1e-12
    pts_G = np.vstack([np.zeros((1, 3)), grid[keep & (np.abs(grid).sum(axis=1) > 0)]])
    R_BG = np.zeros(9)
    mujoco.mju_quat2Mat(R_BG, model.geom_quat[geom])
    return np.asarray(model.geom_pos[geom] + pts_G @ R_BG.reshape(3, 3).T, dtype=float)


@lru_cache(maxsize=256)
def _coarse_to_fine(n: int) -> tuple[int, ...]:
    """The indices 1..n, the end first, then midpoints level by level (early exit on a hit)."""
    order = [n]
    seen = {n, 0}
    stride = 1 << max(n - 1, 1).bit_length()
    while stride >= 1:
        for k in range(stride, n, stride):
            if k not in seen:
                seen.add(k)
                order.append(k)
        stride //= 2
    return tuple(order)


class CollisionChecker:
    """Collision checks of LocoHarv-3's configurations over a compiled MuJoCo model.

    The checker keeps a *current state* (every joint, the base pose, the fruit: see
    :meth:`set_state`, :meth:`set_arm`, :meth:`set_joints`). A check evaluates the current state
    with some arms overridden (``q_by_arm``); the overrides do not change the current state.
    Not thread-safe: one checker per thread.

    Args:
        model: the compiled model, robot included (a world's model or ``robot_spec()``'s). It is
            copied; the original is not modified.
        acm: allowed collisions; default :meth:`AllowedCollisions.default`.
        occupancy: an occupancy map to check the arms against, or ``None``.
        margin_m: clearance [m]: a contact closer than this is a collision (0: only penetration
            counts; negative: tolerate that much penetration).
        arms: joint names per arm; default :data:`locoharv.robot.arms.ARMS`, restricted to the
            arms whose joints are all in ``model``.
        root_body: the robot's root body; its subtree is "the robot".
        cull_environment: switch off environment geoms beyond the robot's reach (exact; only
            for measuring its effect would one turn it off).

    Attributes:
        checks: configurations checked so far (a counter, for benchmarks and tests).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        acm: AllowedCollisions | None = None,
        occupancy: OccupancyQuery | None = None,
        margin_m: float = 0.0,
        arms: Mapping[str, Sequence[str]] | None = None,
        root_body: str = ROBOT_ROOT_BODY,
        cull_environment: bool = True,
    ) -> None:
        self._source = model
        self.model = copy.copy(model)  # private: its collision bits and margins are changed
        self.data = mujoco.MjData(self.model)
        self.margin_m = float(margin_m)
        self.checks = 0
        m = self.model
        self._body_names = tuple(m.body(i).name for i in range(m.nbody))
        self._body_id = {name: i for i, name in enumerate(self._body_names)}
        if root_body not in self._body_id:
            raise UnknownNameError("robot root body", root_body, self._body_names)
        self._root = self._body_id[root_body]
        self._robot_body = _subtree_mask(m, self._root)
        self._robot_geom = self._robot_body[m.geom_bodyid]
        self._geom_body = np.asarray(m.geom_bodyid, dtype=np.intp)

        joint_names = {m.joint(i).name for i in range(m.njnt)}
        if arms is None:
            arms = {a: js for a, js in ARMS.items() if set(js) <= joint_names}
        self._arm_adr: dict[str, NDArray[np.intp]] = {}
        self._arm_moves: dict[str, NDArray[np.bool_]] = {}
        self._arm_limits: dict[str, FloatArray] = {}
        for arm, names in arms.items():
            missing = [j for j in names if j not in joint_names]
            if missing:
                raise UnknownNameError("joint", missing[0], sorted(joint_names))
            ids = [m.joint(j).id for j in names]
            self._arm_adr[arm] = np.array([m.jnt_qposadr[j] for j in ids], dtype=np.intp)
            self._arm_limits[arm] = np.array(m.jnt_range[ids], dtype=float)
            # What the arm moves: the subtrees of its joints' bodies.
            moved = np.zeros(m.nbody, dtype=bool)
            for j in ids:
                moved |= _subtree_mask(m, int(m.jnt_bodyid[j]))
            self._arm_moves[arm] = moved

        # Margins: MuJoCo reports a pair when its distance is below the larger geom margin.
        self._contype0 = m.geom_contype.copy()
        self._conaffinity0 = m.geom_conaffinity.copy()
        if self.margin_m > 0:
            m.geom_margin[self._robot_geom] = np.maximum(
                m.geom_margin[self._robot_geom], self.margin_m
            )
        self._reach_m = _reach_bound(m, self._root, self._robot_body)
        self._cull = bool(cull_environment)
        collides = (self._contype0 | self._conaffinity0) != 0
        self._env_geoms = np.flatnonzero(collides & ~self._robot_geom)
        self._env_infinite = np.isin(m.geom_type[self._env_geoms], _INFINITE_GEOMS)

        self._qpos = m.qpos0.copy()
        self.data.qpos[:] = self._qpos
        # Bodies that give way (hanging fruit, stems): contacts count beyond a push depth.
        self._compliant = np.zeros(m.nbody, dtype=bool)
        self._push_m = 0.0
        self._acm = AllowedCollisions()
        self.set_acm(AllowedCollisions.default(m) if acm is None else acm)
        self._occupancy: OccupancyQuery | None = None
        self.set_occupancy(occupancy)
        self._refresh_environment()

    # --- configuration -------------------------------------------------------------------

    @property
    def acm(self) -> AllowedCollisions:
        """The allowed-collision matrix in use."""
        return self._acm

    @property
    def arms(self) -> tuple[str, ...]:
        """Arm names the checker knows."""
        return tuple(self._arm_adr)

    @property
    def reach_m(self) -> float:
        """Bound on how far any robot geom reaches from the root body [m] (for culling)."""
        return self._reach_m

    @property
    def qpos(self) -> FloatArray:
        """A copy of the current state's ``qpos``."""
        return self._qpos.copy()

    def set_acm(self, acm: AllowedCollisions) -> None:
        """Use ``acm`` from now on.

        Raises:
            UnknownNameError: ``acm`` names a body the model does not have.
        """
        for name in sorted(acm.bodies()):
            if name not in self._body_id:
                raise UnknownNameError("body", name, self._body_names)
        nb = self.model.nbody
        robot = self._robot_body
        # A contact matters when at least one body is the robot's and the pair is not allowed.
        relevant = robot[:, None] | robot[None, :]
        for pair in acm.pairs:
            ids = [self._body_id[n] for n in pair]
            a, b = (ids[0], ids[0]) if len(ids) == 1 else ids
            relevant[a, b] = relevant[b, a] = False
        self._relevant = relevant
        self._acm = acm
        _log.debug("ACM with %d allowed pairs over %d bodies", len(acm.pairs), nb)

    @property
    def compliant(self) -> tuple[str, ...]:
        """Bodies that give way (see :meth:`set_compliant`)."""
        return tuple(self._body_names[i] for i in np.flatnonzero(self._compliant))

    def set_compliant(self, bodies: Iterable[str], push_m: float) -> None:
        """Treat ``bodies`` as obstacles that give way: a contact with one of them is a
        collision only when deeper than ``push_m`` [m] (no clearance kept). For what hangs
        free, such as a neighbouring fruit on its stem, which the arms may push aside but not
        sweep through. An empty ``bodies`` restores rigid obstacles everywhere.

        Raises:
            UnknownNameError: a body the model does not have.
            ValueError: ``push_m`` negative.
        """
        if not push_m >= 0:
            raise ValueError(f"push_m must be >= 0, got {push_m}")
        mask = np.zeros(self.model.nbody, dtype=bool)
        for name in bodies:
            if name not in self._body_id:
                raise UnknownNameError("body", name, self._body_names)
            mask[self._body_id[name]] = True
        self._compliant = mask
        self._push_m = float(push_m)

    @property
    def occupancy(self) -> OccupancyQuery | None:
        """The occupancy map the checker tests against, if any."""
        return self._occupancy

    def set_occupancy(self, occupancy: OccupancyQuery | None) -> None:
        """Check against ``occupancy`` from now on (``None``: no map); probes follow its
        resolution."""
        self._occupancy = occupancy
        if occupancy is None:
            self._probes = np.zeros((0, 3))
            self._probe_body = np.zeros(0, dtype=np.intp)
            return
        spacing = float(occupancy.resolution_m)
        if not spacing > 0:
            raise ValueError(f"occupancy resolution must be > 0 m, got {spacing}")
        m = self.model
        geoms = np.flatnonzero(
            self._robot_geom
            & (self._geom_body != self._root)
            & ((self._contype0 | self._conaffinity0) != 0)
        )
        probes = [_probe_points(m, int(g), spacing) for g in geoms]
        self._probes = np.vstack(probes) if probes else np.zeros((0, 3))
        self._probe_body = (
            np.concatenate(
                [np.full(len(p), m.geom_bodyid[g], dtype=np.intp) for p, g in zip(probes, geoms)]
            )
            if probes
            else np.zeros(0, dtype=np.intp)
        )
        _log.debug(
            "occupancy probes: %d points on %d geoms at %.3f m",
            len(self._probes),
            len(geoms),
            spacing,
        )

    def set_state(self, qpos: ArrayLike) -> None:
        """Copy a live state (every joint, fruit, base pose) from the simulator's data.

        Args:
            qpos: joint positions, shape ``(nq,)`` (``data.qpos``, the base's free joint
                included) [m, rad].
        """
        q = np.asarray(qpos, dtype=float)
        if q.shape != (self.model.nq,):
            raise ValueError(f"qpos must have shape ({self.model.nq},), got {q.shape}")
        self._qpos[:] = q
        self._refresh_environment()

    def set_arm(self, arm: str, q: ArrayLike) -> None:
        """Set ``arm``'s joints [rad] in the current state."""
        adr = self._adr(arm)
        self._qpos[adr] = self._arm_q(arm, q)
        self.data.qpos[adr] = self._qpos[adr]

    def set_joints(self, values: Mapping[str, float]) -> None:
        """Set single joints by name in the current state (end effectors: ``left_pincher``,
        ``right_finger0``..``2``, ``right_roll``) [rad or m]."""
        for name, value in values.items():
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                names = [self.model.joint(i).name for i in range(self.model.njnt)]
                raise UnknownNameError("joint", name, names)
            adr = self.model.jnt_qposadr[jid]
            self._qpos[adr] = self.data.qpos[adr] = float(value)

    def joint_limits(self, arm: str) -> FloatArray:
        """``arm``'s joint limits [rad], shape ``(n, 2)``: lower, upper."""
        self._adr(arm)
        return self._arm_limits[arm].copy()

    def arm_q(self, arm: str) -> FloatArray:
        """``arm``'s joints in the current state [rad]."""
        return self._qpos[self._adr(arm)].copy()

    def _adr(self, arm: str) -> NDArray[np.intp]:
        if arm not in self._arm_adr:
            raise UnknownNameError("arm", arm, tuple(self._arm_adr))
        return self._arm_adr[arm]

    def _arm_q(self, arm: str, q: ArrayLike) -> FloatArray:
        qa = np.asarray(q, dtype=float)
        n = len(self._adr(arm))
        if qa.shape != (n,):
            raise ValueError(f"{arm}: expected {n} joint values, got shape {qa.shape}")
        return qa

    def _refresh_environment(self) -> None:
        """Forward kinematics of the current state; switch off unreachable environment geoms."""
        m, d = self.model, self.data
        d.qpos[:] = self._qpos
        mujoco.mj_kinematics(m, d)
        env = self._env_geoms
        keep = np.ones(env.size, dtype=bool)
        if self._cull and math.isfinite(self._reach_m):
            # Distance from the root to each geom's bounding box (in the geom's frame).
            R_WG = d.geom_xmat[env].reshape(-1, 3, 3)
            p_G = np.einsum("nji,nj->ni", R_WG, d.xpos[self._root] - d.geom_xpos[env])
            box = m.geom_aabb[env]  # (n, 6): centre and half sizes in the geom frame
            dist = np.linalg.norm(np.maximum(np.abs(p_G - box[:, :3]) - box[:, 3:], 0.0), axis=1)
            slack = self._reach_m + max(self.margin_m, 0.0) + 1e-3
            keep = self._env_infinite | (dist <= slack)
        m.geom_contype[env] = np.where(keep, self._contype0[env], 0)
        m.geom_conaffinity[env] = np.where(keep, self._conaffinity0[env], 0)
        _log.debug("environment: %d of %d collidable geoms in reach", keep.sum(), env.size)

    # --- checks --------------------------------------------------------------------------

    def _evaluate(self, q_by_arm: Mapping[str, ArrayLike] | None) -> None:
        """Kinematics and contacts of the current state with ``q_by_arm`` overriding it."""
        d = self.data
        if q_by_arm:
            for arm, q in q_by_arm.items():
                d.qpos[self._adr(arm)] = q
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        if q_by_arm:
            for arm in q_by_arm:
                adr = self._arm_adr[arm]
                d.qpos[adr] = self._qpos[adr]
        self.checks += 1

    def _moved_mask(
        self, q_by_arm: Mapping[str, ArrayLike] | None, moving_only: bool
    ) -> NDArray[np.bool_] | None:
        """Bodies the overridden arms move, or None (every body counts)."""
        if not moving_only or not q_by_arm:
            return None
        moved = np.zeros(self.model.nbody, dtype=bool)
        for arm in q_by_arm:
            moved |= self._arm_moves[arm]
        return moved

    def _colliding_contacts(
        self, moved: NDArray[np.bool_] | None = None, margin_m: float | None = None
    ) -> NDArray[np.intp]:
        """Indices of the contacts in ``data`` that are collisions (with ``moved``: only
        those with a moved body; ``margin_m`` instead of the checker's clearance, at most it)."""
        d = self.data
        if d.ncon == 0:
            return np.zeros(0, dtype=np.intp)
        geom = d.contact.geom
        body = self._geom_body[geom]
        soft = self._compliant[body[:, 0]] | self._compliant[body[:, 1]]
        clearance = self.margin_m if margin_m is None else min(margin_m, self.margin_m)
        limit = np.where(soft, -self._push_m, clearance)
        bad = self._relevant[body[:, 0], body[:, 1]] & (d.contact.dist < limit)
        if moved is not None:
            bad &= moved[body[:, 0]] | moved[body[:, 1]]
        return np.flatnonzero(bad)

    def _probe_world(self) -> FloatArray:
        """Occupancy probes in the world frame at the last kinematics [m], shape ``(k, 3)``."""
        d = self.data
        R = d.xmat[self._probe_body].reshape(-1, 3, 3)
        return np.einsum("nij,nj->ni", R, self._probes) + d.xpos[self._probe_body]

    def _occupied_probes(self, moved: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
        if self._occupancy is None or len(self._probes) == 0:
            return np.zeros(0, dtype=bool)
        hits = np.asarray(self._occupancy.occupied(self._probe_world()), dtype=bool)
        return hits if moved is None else hits & moved[self._probe_body]

    def is_valid(
        self,
        q_by_arm: Mapping[str, ArrayLike] | None = None,
        moving_only: bool = False,
        margin_m: float | None = None,
    ) -> bool:
        """Whether the current state, with ``q_by_arm`` overriding some arms, is collision-free.

        Self-collision among Spot's body, the Spot arm and both small arms; the robot against
        the environment; the arms against the occupancy map (if any).

        Args:
            q_by_arm: joint values [rad] by arm name (``spot_arm``, ``left_arm``, ``right_arm``);
                arms not given keep their current state.
            moving_only: count only collisions of a body that the arms in ``q_by_arm`` move.
                A contact between two bodies none of them moves is there whatever they do
                (e.g. the closed pincher touching a second stem while the right arm plans),
                so it must not make every configuration of the moving arm invalid.
            margin_m: a smaller clearance than the checker's for this check [m] (0: only
                touching counts), e.g. to tell a start that is merely too close from one in
                contact.
        """
        self._evaluate(q_by_arm)
        d = self.data
        moved = self._moved_mask(q_by_arm, moving_only)
        if d.ncon and self._colliding_contacts(moved, margin_m).size:
            return False
        return self._occupancy is None or not self._occupied_probes(moved).any()

    def arm_validity(self, arm: str) -> Callable[[np.ndarray], bool]:
        """``is_valid(q)`` for ``arm``'s joints [rad], every other joint at the current state
        (for ``solve_ik`` and OMPL); only collisions of the bodies ``arm`` moves count."""
        self._adr(arm)  # fail now on an unknown arm, not at the first check

        def is_valid(q: np.ndarray) -> bool:
            return self.is_valid({arm: q}, moving_only=True)

        return is_valid

    def motion_validity(
        self, arm: str, max_step_rad: float = math.radians(1.0)
    ) -> Callable[[np.ndarray, np.ndarray], bool]:
        """``check_motion(q_a, q_b)`` for ``arm`` (an OMPL motion validator)."""
        self._adr(arm)

        def check(q_a: np.ndarray, q_b: np.ndarray) -> bool:
            return self.check_motion(arm, q_a, q_b, max_step_rad)

        return check

    def check_motion(
        self,
        arm: str,
        q_a: ArrayLike,
        q_b: ArrayLike,
        max_step_rad: float = math.radians(1.0),
        include_start: bool = False,
    ) -> bool:
        """Whether the straight joint-space edge q_a → q_b of ``arm`` is collision-free.

        The edge is sampled at q_a + (k/n)(q_b − q_a), k = 1..n (k = 0 too with
        ``include_start``), n = ⌈max_j |q_b,j − q_a,j| / max_step_rad⌉, so that no joint moves
        more than ``max_step_rad`` between samples; the end first, then midpoints coarse to
        fine, so a colliding edge usually fails after a few checks. The same sampling as
        ``planning.paths``.

        Args:
            arm: the moving arm; the rest stays at the current state.
            q_a: start [rad]; assumed valid unless ``include_start``.
            q_b: end [rad].
            max_step_rad: largest joint step between samples [rad] (1° by default).
            include_start: check q_a as well.
        """
        if not max_step_rad > 0:
            raise ValueError(f"max_step_rad must be > 0, got {max_step_rad}")
        qa, qb = self._arm_q(arm, q_a), self._arm_q(arm, q_b)
        delta = qb - qa
        n = max(1, math.ceil(float(np.max(np.abs(delta))) / max_step_rad - 1e-9))
        if include_start and not self.is_valid({arm: qa}, moving_only=True):
            return False
        return all(
            self.is_valid({arm: qa + (k / n) * delta}, moving_only=True) for k in _coarse_to_fine(n)
        )

    def contacts(self, q_by_arm: Mapping[str, ArrayLike] | None = None) -> list[tuple[str, str]]:
        """Colliding body pairs (robot body first), in contact order, without repeats; an
        occupancy hit is ``(body, "occupancy")``."""
        return [(c[0], c[1]) for c in self._details(q_by_arm)]

    def first_collision(
        self, q_by_arm: Mapping[str, ArrayLike] | None = None
    ) -> tuple[str, str] | None:
        """The first colliding body pair (robot body first), or ``None`` when valid."""
        found = self.contacts(q_by_arm)
        return found[0] if found else None

    def explain(
        self, q_by_arm: Mapping[str, ArrayLike] | None = None, moving_only: bool = False
    ) -> str:
        """A message naming every collision, e.g. ``"left_arm_link3 (left_arm_link3_geom) hits
        tree0 (tree0_branch2) by 12.0 mm"``; empty when valid (``moving_only`` as in
        :meth:`is_valid`)."""
        parts = []
        for body1, body2, geom1, geom2, depth in self._details(q_by_arm, moving_only):
            if body2 == OCCUPANCY_NAME:
                parts.append(f"{body1} hits an occupied voxel")
            else:
                parts.append(f"{body1} ({geom1}) hits {body2} ({geom2}) by {depth * 1e3:.1f} mm")
        return "; ".join(parts)

    def require_valid(self, q_by_arm: Mapping[str, ArrayLike] | None = None) -> None:
        """Raise :class:`CollisionError` naming the bodies if the configuration collides."""
        details = self._details(q_by_arm)
        if details:
            raise CollisionError([(c[0], c[1]) for c in details], self.explain(q_by_arm))

    def _details(
        self, q_by_arm: Mapping[str, ArrayLike] | None, moving_only: bool = False
    ) -> list[tuple[str, str, str, str, float]]:
        self._evaluate(q_by_arm)
        m, d = self.model, self.data
        out: list[tuple[str, str, str, str, float]] = []
        seen: set[tuple[str, str]] = set()
        moved = self._moved_mask(q_by_arm, moving_only)
        idx = self._colliding_contacts(moved)
        if idx.size:
            geoms = d.contact.geom[idx]
            dists = d.contact.dist[idx]
            for (g1, g2), dist in zip(geoms, dists):
                if not self._robot_geom[g1]:
                    g1, g2 = g2, g1
                b1 = self._body_names[self._geom_body[g1]]
                b2 = self._body_names[self._geom_body[g2]]
                if (b1, b2) in seen:
                    continue
                seen.add((b1, b2))
                out.append((b1, b2, m.geom(g1).name, m.geom(g2).name, float(-dist)))
        hits = self._occupied_probes(moved)
        for b in dict.fromkeys(self._probe_body[hits].tolist()):
            out.append((self._body_names[b], OCCUPANCY_NAME, "", "", math.nan))
        return out

"""Collision checking over the twin: the role MoveIt's checker plays in the paper.

:class:`CollisionChecker` answers "is this configuration collision-free?" for the three arms of
a harvester (LocoHarv-3's ``HarvesterSpec`` by default) against themselves, Spot's body and the
environment of a compiled MuJoCo model (the world's model, robot included), and optionally
against a 3D occupancy map (for NBV):

* **Contacts.** The checker owns a copy of the model and an ``MjData``. A check writes the arm
  joints into ``qpos``, runs ``mj_kinematics`` and ``mj_collision`` and scans ``data.contact``:
  a contact is a collision when one of its bodies belongs to the robot (the subtree rooted at
  ``body``), its signed distance is below ``margin_m`` (penetration for ``margin_m = 0``), and
  the allowed-collision matrix (:mod:`locoharv.planning.acm`) does not list its body pair.
  Contacts among non-robot bodies (fruit on a branch) are ignored. MuJoCo's own filters drop
  parent-child pairs and bodies welded together; the contype/conaffinity bits of
  ``robot/model.py`` drop pairs that never matter (fruit vs tree, leaves).
* **Environment culling.** The environment does not move during checks (:meth:`set_state` fixes
  it), so after each state change the checker switches off, in its private model copy, every
  environment geom whose bounding box lies beyond the robot's reach
  (:func:`~locoharv.planning.robot_geometry.reach_bound`). Planes and height fields are always
  kept. This is exact (it never hides a contact) and cuts ``mj_collision``'s broad phase to the
  neighbourhood of the robot.
* **Occupancy.** Each robot link geom (the base excluded: it stands on the ground the map holds)
  is represented by probe points at the map's resolution
  (:func:`~locoharv.planning.robot_geometry.probe_points`); a configuration collides with the
  map when ``occupancy.occupied`` reports any probe. Grasp targets (fruit, peduncle) are in the
  map as well, so the occupancy check is for NBV and approach motions, not for the grasp.

Joint limits are not checked here: the IK and the planners' state spaces enforce them.

Known limitation of the contact test (MuJoCo 4.0.1): the analytic capsule-box collider reports
no contact while a capsule's axis passes through a *thin* box (a few millimetres) at an oblique
angle, so a single deeply embedded state can pass. Motion edges still fail, because the states
where the capsule meets the box's faces are shallow and detected; :meth:`check_motion`'s 1°
steps land on them as long as a link moves less than its radius plus the box's half-thickness
per step (``tests/planning/test_collision.py`` crosses a 2 mm wall at five angles). Joint
steps of 1° move the hand, 1.4 m from the shoulder, by up to about 25 mm, so paths that must
not touch thin plates near the hand are better re-checked at a finer step. A check takes a few
tens of microseconds (``experiments.bench_planning_parts.benchmark_collision``).
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import lru_cache

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import CollisionError, UnknownNameError
from locoharv.planning.acm import AllowedCollisions
from locoharv.planning.robot_geometry import OccupancyProbes, reach_bound, subtree_mask
from locoharv.planning.scene import OccupancyQuery
from locoharv.robot.spec import LOCOHARV3, HarvesterSpec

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

# LocoHarv-3's names, for callers that import them from here (``HarvesterSpec`` holds them).
ROBOT_ROOT_BODY = LOCOHARV3.root_body
PINCHER_BODIES: tuple[str, ...] = LOCOHARV3.pincher_bodies
CAGE_BODIES: tuple[str, ...] = LOCOHARV3.cage_bodies
OCCUPANCY_NAME = "occupancy"  # the "body" an occupancy hit is reported against

_INFINITE_GEOMS = (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_HFIELD)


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
    """Collision checks of a harvester's configurations over a compiled MuJoCo model.

    The checker keeps a *current state* (every joint, the base pose, the fruit: see
    :meth:`set_state`, :meth:`set_arm`, :meth:`set_joints`). A check evaluates the current state
    with some arms overridden (``q_by_arm``); the overrides do not change the current state.
    Not thread-safe: one checker per thread.

    Args:
        model: the compiled model, robot included (a world's model or ``robot_spec()``'s). It is
            copied; the original is not modified.
        acm: allowed collisions; default ``AllowedCollisions.default(model, spec)``.
        occupancy: an occupancy map to check the arms against, or ``None``.
        margin_m: clearance [m]: a contact closer than this is a collision (0: only penetration
            counts; negative: tolerate that much penetration).
        arms: joint names per arm; default ``spec.arms``, restricted to the arms whose joints
            are all in ``model``.
        root_body: the robot's root body, its subtree is "the robot"; default ``spec.root_body``.
        cull_environment: switch off environment geoms beyond the robot's reach (exact; only
            for measuring its effect would one turn it off).
        spec: the harvester the defaults come from (LocoHarv-3).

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
        root_body: str | None = None,
        cull_environment: bool = True,
        *,
        spec: HarvesterSpec = LOCOHARV3,
    ) -> None:
        root_body = spec.root_body if root_body is None else root_body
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
        self._robot_body = subtree_mask(m, self._root)
        self._robot_geom = self._robot_body[m.geom_bodyid]
        self._geom_body = np.asarray(m.geom_bodyid, dtype=np.intp)

        joint_names = {m.joint(i).name for i in range(m.njnt)}
        if arms is None:
            arms = {a: js for a, js in spec.arms.items() if set(js) <= joint_names}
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
                moved |= subtree_mask(m, int(m.jnt_bodyid[j]))
            self._arm_moves[arm] = moved

        # Margins: MuJoCo reports a pair when its distance is below the larger geom margin.
        self._contype0 = m.geom_contype.copy()
        self._conaffinity0 = m.geom_conaffinity.copy()
        if self.margin_m > 0:
            m.geom_margin[self._robot_geom] = np.maximum(
                m.geom_margin[self._robot_geom], self.margin_m
            )
        self._reach_m = reach_bound(m, self._root, self._robot_body)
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
        self.set_acm(AllowedCollisions.default(m, spec) if acm is None else acm)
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
            self._probes = OccupancyProbes.none()
            return
        spacing = float(occupancy.resolution_m)
        if not spacing > 0:
            raise ValueError(f"occupancy resolution must be > 0 m, got {spacing}")
        geoms = np.flatnonzero(
            self._robot_geom
            & (self._geom_body != self._root)
            & ((self._contype0 | self._conaffinity0) != 0)
        )
        self._probes = OccupancyProbes.of_geoms(self.model, geoms, spacing)
        _log.debug(
            "occupancy probes: %d on %d geoms at %.3f m", len(self._probes), len(geoms), spacing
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

    def _occupied_probes(self, moved: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
        if self._occupancy is None or len(self._probes) == 0:
            return np.zeros(0, dtype=bool)
        hits = np.asarray(self._occupancy.occupied(self._probes.world(self.data)), dtype=bool)
        return hits if moved is None else hits & moved[self._probes.body]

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

    def arms_apart(self, q_by_arm: Mapping[str, ArrayLike]) -> bool:
        """Whether the arms in ``q_by_arm`` (two or more), each at its joints [rad], keep clear
        of one another: only contacts between bodies two different arms move count, with the
        checker's clearance and allowed-collision matrix. Each arm's collisions with the rest
        of the robot, the environment and the map are its own :meth:`is_valid`; this is the
        check two motions run together add (``planning.sequence.pair_keeps_apart``)."""
        arms = list(q_by_arm)
        if len(arms) < 2:
            raise ValueError(f"arms_apart needs two arms or more, got {arms}")
        self._evaluate(q_by_arm)
        idx = self._colliding_contacts()
        if not idx.size:
            return True
        body = self._geom_body[self.data.contact.geom[idx]]
        for i, a in enumerate(arms):
            for b in arms[i + 1 :]:
                ma, mb = self._arm_moves[a], self._arm_moves[b]
                if np.any((ma[body[:, 0]] & mb[body[:, 1]]) | (mb[body[:, 0]] & ma[body[:, 1]])):
                    return False
        return True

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
        tree0 (tree0_branch2) by 12.0 mm"``, or for the occupancy map ``"left_arm_link3 hits an
        occupied voxel at [x, y, z] m, 3 probes"`` (the first probe hit, in the world frame);
        empty when valid (``moving_only`` as in :meth:`is_valid`)."""
        parts = []
        for body1, body2, geom1, geom2, depth in self._details(q_by_arm, moving_only):
            if body2 == OCCUPANCY_NAME:
                # geom2 holds where: the first hit probe (world frame) and the probes hit.
                parts.append(f"{body1} hits an occupied voxel {geom2}")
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
        if hits.any():
            points = self._probes.world(self.data)
            bodies = self._probes.body
            for b in dict.fromkeys(bodies[hits].tolist()):
                mine = hits & (bodies == b)
                where = np.round(points[np.flatnonzero(mine)[0]], 3).tolist()
                n = int(mine.sum())
                probes = f"{n} probe{'s' if n > 1 else ''}"
                out.append(
                    (self._body_names[b], OCCUPANCY_NAME, "", f"at {where} m, {probes}", math.nan)
                )
        return out

"""Tests of planning/collision.py: the allowed-collision matrix, self- and environment
collisions on the twin, occupancy voxels, motion edges at 1° and the environment culling."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from locoharv.errors import CollisionError, UnknownNameError
from locoharv.planning.collision import (
    CAGE_BODIES,
    PINCHER_BODIES,
    AllowedCollisions,
    CollisionChecker,
    OccupancyQuery,
)
from locoharv.planning.robot_geometry import geom_distance, probe_points
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc
from locoharv.robot.model import CONTYPE_ROBOT, CONTYPE_WORLD, robot_spec
from locoharv.sim.base import base_qpos_address
from locoharv.sim.scene import load_scene
from locoharv.sim.world import World, build_world

SPOT_ARM_BODIES = {"arm_link_el1", "arm_link_wr0", "arm_link_wr1", "dual_arm_mount"}
LEFT_ARM_BODIES = {"left_arm_link1", "left_arm_link2", "left_arm_link3", "left_arm_link4"}
LEFT_ARM_BODIES |= {"left_jaw"}

# A tiny robot: a mocap base "body" with an arm yawing about z (j1) and pitching about y (j2),
# a floor, and a 2 mm thin wall at 45° of yaw, 0.35 m out (by default across the sweep).
_TINY = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" contype="1" conaffinity="0"/>
    <body name="wall" pos="{wx} {wy} 0.5" euler="0 0 {yaw}">
      <geom name="wall_geom" type="box" size="0.05 0.001 0.2" contype="1" conaffinity="2"/>
    </body>
    <body name="body" mocap="true" pos="0 0 0.5">
      <geom name="base_box" type="box" size="0.1 0.1 0.05" contype="2" conaffinity="7"/>
      <body name="link1" pos="0 0 0.1">
        <joint name="j1" type="hinge" axis="0 0 1" range="-3 3"/>
        <geom name="link1_geom" type="capsule" fromto="0 0 0 0 0 0.05" size="0.02"
              contype="2" conaffinity="7"/>
        <body name="link2" pos="0 0 0.05">
          <joint name="j2" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
          <geom name="link2_geom" type="capsule" fromto="0 0 0 0.5 0 0" size="0.02"
                contype="2" conaffinity="7"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
TINY_ARMS = {"arm": ("j1", "j2")}


def tiny_model(wall_yaw_deg: float = 45.0) -> mujoco.MjModel:
    r = 0.35
    xml = _TINY.format(wx=r * math.cos(math.pi / 4), wy=r * math.sin(math.pi / 4), yaw=wall_yaw_deg)
    return mujoco.MjModel.from_xml_string(xml)


class BoxOccupancy:
    """An occupancy map with one occupied axis-aligned box [m]."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, resolution_m: float = 0.02) -> None:
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        self.resolution_m = resolution_m

    def occupied(self, points_W: np.ndarray) -> np.ndarray:
        return np.all((points_W >= self.lo) & (points_W <= self.hi), axis=1)


@pytest.fixture(scope="module")
def robot_model() -> mujoco.MjModel:
    return robot_spec().compile()


@pytest.fixture(scope="module")
def lab() -> World:
    return build_world(load_scene("lab"), 0)


def ready_checker(model: mujoco.MjModel, **kwargs: object) -> CollisionChecker:
    """The Spot arm stretched forward, both small arms folded."""
    checker = CollisionChecker(model, **kwargs)  # type: ignore[arg-type]
    checker.set_arm("spot_arm", sc.ARM_READY_Q)
    checker.set_arm("left_arm", dac.LEFT_ARM.folded)
    checker.set_arm("right_arm", dac.RIGHT_ARM.folded)
    return checker


def site_position(checker: CollisionChecker, site: str, q_by_arm: dict) -> np.ndarray:
    checker.is_valid(q_by_arm)  # runs the kinematics of that configuration
    return checker.data.site_xpos[checker.model.site(site).id].copy()


# --- the allowed-collision matrix ----------------------------------------------------------


def test_acm_is_symmetric_immutable_data(robot_model: mujoco.MjModel) -> None:
    acm = AllowedCollisions()
    allowed = acm.allow("a", "b")
    assert allowed.allows("b", "a") and allowed.allows("a", "b")
    assert not acm.allows("a", "b")  # the original is unchanged
    grasp = allowed.grasping(PINCHER_BODIES, ["ped0", "ped1"], CAGE_BODIES, ["fruit"])
    assert grasp.allows("left_jaw", "ped1") and grasp.allows("fruit", "right_finger2")
    assert not grasp.allows("left_jaw", "fruit") and not grasp.allows("right_ring", "ped0")
    # The default keeps only pairs whose bodies exist in the model.
    assert AllowedCollisions.default(robot_model).allows("arm_link_sh1", "arm_link_el1")
    assert AllowedCollisions.default(tiny_model()).allows("body", "world")
    assert not AllowedCollisions.default(tiny_model()).allows("arm_link_sh1", "arm_link_el1")


def test_unknown_names_list_the_choices(robot_model: mujoco.MjModel) -> None:
    with pytest.raises(UnknownNameError, match="tree9"):
        CollisionChecker(robot_model, acm=AllowedCollisions().allow("left_jaw", "tree9"))
    checker = CollisionChecker(robot_model)
    with pytest.raises(UnknownNameError, match="available: spot_arm, left_arm, right_arm"):
        checker.arm_validity("third_arm")
    with pytest.raises(ValueError, match="4 joint values"):
        checker.set_arm("left_arm", [0.0, 0.0, 0.0])


# --- the twin: self-collision --------------------------------------------------------------


def test_folded_and_extended_poses_are_valid(robot_model: mujoco.MjModel) -> None:
    checker = ready_checker(robot_model)
    for left, right in (
        (dac.LEFT_ARM.folded, dac.RIGHT_ARM.folded),
        (dac.LEFT_ARM.extended, dac.RIGHT_ARM.extended),
        (dac.LEFT_ARM.folded, dac.RIGHT_ARM.extended),
    ):
        q = {"left_arm": left, "right_arm": right}
        assert checker.is_valid(q), checker.explain(q)
        assert checker.first_collision(q) is None


def test_stowed_forearm_on_humerus_is_allowed_by_design(robot_model: mujoco.MjModel) -> None:
    q = {"spot_arm": sc.ARM_STOW_Q, "left_arm": dac.LEFT_ARM.extended}
    q["right_arm"] = dac.RIGHT_ARM.extended
    strict = CollisionChecker(robot_model, acm=AllowedCollisions())
    assert strict.contacts(q) == [("arm_link_sh1", "arm_link_el1")]
    assert CollisionChecker(robot_model).is_valid(q)


def test_left_arm_into_the_mount_or_forearm_is_invalid_and_named(
    robot_model: mujoco.MjModel,
) -> None:
    checker = ready_checker(robot_model)
    rng = np.random.default_rng(3)
    lo, hi = np.array(dac.LEFT_ARM.lower), np.array(dac.LEFT_ARM.upper)
    found = None
    for _ in range(2000):
        q = rng.uniform(lo, hi)
        pair = checker.first_collision({"left_arm": q})
        if pair is not None and pair[0] in LEFT_ARM_BODIES and pair[1] in SPOT_ARM_BODIES:
            found = (q, pair)
            break
    assert found is not None, "no left-arm configuration hits the mount or the Spot forearm"
    q, pair = found
    assert not checker.arm_validity("left_arm")(q)
    message = checker.explain({"left_arm": q})
    assert pair[0] in message and pair[1] in message and "mm" in message
    with pytest.raises(CollisionError) as err:
        checker.require_valid({"left_arm": q})
    assert pair in err.value.pairs
    # Every reported pair allowed: the configuration becomes valid (the ACM is what decides).
    acm = checker.acm
    for a, b in checker.contacts({"left_arm": q}):
        acm = acm.allow(a, b)
    checker.set_acm(acm)
    assert checker.is_valid({"left_arm": q})


def test_arms_apart_counts_only_the_arms_meeting_each_other(robot_model: mujoco.MjModel) -> None:
    checker = ready_checker(robot_model)
    rng = np.random.default_rng(4)
    limits = {
        "left_arm": (np.array(dac.LEFT_ARM.lower), np.array(dac.LEFT_ARM.upper)),
        "right_arm": (np.array(dac.RIGHT_ARM.lower), np.array(dac.RIGHT_ARM.upper)),
    }
    meet = alone = None
    for _ in range(4000):
        q = {arm: rng.uniform(lo, hi) for arm, (lo, hi) in limits.items()}
        pairs = checker.contacts(q)
        sides = [{a.split("_")[0], b.split("_")[0]} for a, b in pairs]
        between = [s for s in sides if s == {"left", "right"}]
        if between and meet is None:
            meet = q
        if pairs and not between and alone is None:
            alone = q
        if meet is not None and alone is not None:
            break
    assert meet is not None and alone is not None
    assert not checker.arms_apart(meet)
    # Colliding, but not with each other (an arm into the mount, the Spot arm, the body).
    assert not checker.is_valid(alone) and checker.arms_apart(alone)
    extended = {"left_arm": dac.LEFT_ARM.extended, "right_arm": dac.RIGHT_ARM.extended}
    assert checker.arms_apart(extended)
    with pytest.raises(ValueError, match="two arms"):
        checker.arms_apart({"left_arm": dac.LEFT_ARM.extended})


def test_overrides_leave_the_current_state_alone(robot_model: mujoco.MjModel) -> None:
    checker = ready_checker(robot_model)
    before = checker.qpos
    checker.is_valid({"left_arm": [1.0, 1.0, 1.0, 1.0], "spot_arm": np.zeros(6)})
    np.testing.assert_array_equal(checker.qpos, before)
    np.testing.assert_array_equal(checker.arm_q("left_arm"), dac.LEFT_ARM.folded)
    assert checker.is_valid()


# --- the twin: environment -----------------------------------------------------------------


def _with_box_at(center: np.ndarray, half: float) -> mujoco.MjModel:
    spec = robot_spec()
    box = spec.worldbody.add_body(name="obstacle", pos=center.tolist())
    box.add_geom(
        name="obstacle_box",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[half] * 3,
        contype=CONTYPE_WORLD,
        conaffinity=CONTYPE_ROBOT,
    )
    return spec.compile()


def test_a_box_at_the_hand_is_detected_and_a_margin_keeps_clear(
    robot_model: mujoco.MjModel,
) -> None:
    q = {"left_arm": dac.LEFT_ARM.folded, "right_arm": dac.RIGHT_ARM.folded}
    hand = site_position(ready_checker(robot_model), "hand", q)
    checker = ready_checker(_with_box_at(hand, 0.03))
    assert not checker.is_valid(q)
    pair = checker.first_collision(q)
    assert pair is not None and pair[1] == "obstacle"
    assert pair[0] in SPOT_ARM_BODIES | {"arm_link_wr1"}
    # The Spot arm swung aside clears it.
    assert checker.is_valid({"spot_arm": np.r_[1.2, sc.ARM_READY_Q[1:]], **q})
    # A box 2 cm above the hand's highest geom: valid, unless a 3 cm clearance is required.
    top = _highest_point(ready_checker(robot_model), q)
    box_center = np.array([hand[0], hand[1], top + 0.02 + 0.01])
    assert ready_checker(_with_box_at(box_center, 0.01)).is_valid(q)
    assert not ready_checker(_with_box_at(box_center, 0.01), margin_m=0.03).is_valid(q)


def test_an_arm_plans_past_a_contact_it_cannot_change(robot_model: mujoco.MjModel) -> None:
    """A box touching the (stationary) left arm blocks the whole state, but not the right
    arm's motion: ``arm_validity`` and ``check_motion`` count only what the arm moves."""
    q = {"left_arm": dac.LEFT_ARM.folded, "right_arm": dac.RIGHT_ARM.folded}
    checker = ready_checker(robot_model)
    checker.is_valid(q)
    m, d = checker.model, checker.data
    jaw = d.xpos[m.body("left_jaw").id].copy()
    checker = ready_checker(_with_box_at(jaw, 0.01))
    assert not checker.is_valid(q)
    assert not checker.is_valid({"right_arm": dac.RIGHT_ARM.folded})
    assert checker.is_valid({"right_arm": dac.RIGHT_ARM.folded}, moving_only=True)
    assert checker.explain({"right_arm": dac.RIGHT_ARM.folded}, moving_only=True) == ""
    assert checker.arm_validity("right_arm")(np.asarray(dac.RIGHT_ARM.folded))
    q_right = np.asarray(dac.RIGHT_ARM.folded) + np.array([0.2, 0.1, 0.0])
    assert checker.check_motion("right_arm", dac.RIGHT_ARM.folded, q_right, include_start=True)
    # The arm that touches it still sees it, and so does the Spot arm that carries both.
    assert not checker.arm_validity("left_arm")(np.asarray(dac.LEFT_ARM.folded))
    assert "obstacle" in checker.explain({"left_arm": dac.LEFT_ARM.folded}, moving_only=True)
    assert not checker.arm_validity("spot_arm")(np.asarray(sc.ARM_READY_Q))


def test_a_compliant_obstacle_may_be_pushed_up_to_its_depth(
    robot_model: mujoco.MjModel,
) -> None:
    q = {"left_arm": dac.LEFT_ARM.folded, "right_arm": dac.RIGHT_ARM.folded}
    top = _highest_point(ready_checker(robot_model), q)
    hand = site_position(ready_checker(robot_model), "hand", q)
    # A small box lowered onto the wrist until it sinks in by a few millimetres.
    for dz in np.arange(0.0, 0.1, 0.002):
        checker = ready_checker(_with_box_at(np.array([hand[0], hand[1], top + 0.01 - dz]), 0.01))
        if not checker.is_valid(q):
            break
    m, d = checker.model, checker.data
    box = m.body("obstacle").id
    depth = max(-d.contact.dist[i] for i in range(d.ncon)
                if box in (m.geom_bodyid[d.contact.geom[i][0]],
                           m.geom_bodyid[d.contact.geom[i][1]]))  # fmt: skip
    assert 0.0 < depth < 0.01
    checker.set_compliant(["obstacle"], depth + 1e-3)
    assert checker.compliant == ("obstacle",)
    assert checker.is_valid(q)  # no clearance is kept from what gives way
    checker.set_compliant(["obstacle"], depth - 1e-3)
    assert not checker.is_valid(q)
    checker.set_compliant((), 0.0)
    assert not checker.is_valid(q) and checker.compliant == ()
    with pytest.raises(UnknownNameError):
        checker.set_compliant(["no_such_body"], 0.01)
    with pytest.raises(ValueError, match="push_m"):
        checker.set_compliant(["obstacle"], -0.01)


def _highest_point(checker: CollisionChecker, q: dict) -> float:
    """Top of the wrist, mount and camera geoms near the hand [m] (bounding spheres)."""
    checker.is_valid(q)
    m, d = checker.model, checker.data
    names = ("arm_wrist_roll", "mount_base", "d435i_housing", "left_arm_hub", "right_arm_hub")
    ids = [m.geom(n).id for n in names]
    return float(np.max(d.geom_xpos[ids, 2] + m.geom_rbound[ids]))


def test_pincher_on_the_peduncle_needs_the_grasp_acm(lab: World) -> None:
    """Lab world: move the base so that a jaw pad sits on the fruit's grasp point."""
    fruit = lab.fruits[0]
    checker = ready_checker(lab.model)
    q = {"left_arm": dac.LEFT_ARM.extended}
    checker.is_valid(q)
    d, m = checker.data, checker.model
    jaw = d.geom_xpos[m.geom("left_jaw_pad").id].copy()  # a pad of the servo-side jaw
    grasp = d.site_xpos[m.site(fruit.grasp_site).id].copy()
    qpos = checker.qpos.copy()
    base = base_qpos_address(m)
    qpos[base : base + 3] += grasp - jaw
    checker.set_state(qpos)
    assert not checker.is_valid(q)
    hits = checker.contacts(q)
    assert hits and all(a in PINCHER_BODIES and b in fruit.peduncle_bodies for a, b in hits)
    acm = checker.acm.grasping(PINCHER_BODIES, fruit.peduncle_bodies, CAGE_BODIES, [fruit.body])
    checker.set_acm(acm)
    assert checker.is_valid(q), checker.explain(q)


def test_set_state_copies_a_simulated_state(lab: World) -> None:
    """A fruit displaced in the simulator's qpos moves in the checker too."""
    fruit = lab.fruits[0]
    checker = ready_checker(lab.model)
    q = {"left_arm": dac.LEFT_ARM.extended}
    tool = site_position(checker, "left_ee", q)
    m = lab.model
    qpos = checker.qpos
    # Shift the fruit (a free body welded to its peduncle) so that it sits on the tool.
    free = m.jnt_qposadr[m.body_jntadr[m.body(fruit.body).id]]
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(m, data)
    fruit_pos = data.xipos[m.body(fruit.body).id]
    qpos[free : free + 3] += tool - fruit_pos
    checker.set_state(qpos)
    assert not checker.is_valid(q)
    assert any(b == fruit.body for _, b in checker.contacts(q))


# --- occupancy -----------------------------------------------------------------------------


def test_an_occupied_voxel_box_blocks_a_configuration(robot_model: mujoco.MjModel) -> None:
    extended = {"left_arm": dac.LEFT_ARM.extended, "right_arm": dac.RIGHT_ARM.extended}
    plain = ready_checker(robot_model)
    plain.is_valid(extended)
    pad = plain.data.geom_xpos[robot_model.geom("left_jaw_pad").id].copy()  # a pincher pad
    occupancy = BoxOccupancy(pad - 0.01, pad + 0.01, resolution_m=0.02)
    assert isinstance(occupancy, OccupancyQuery)
    checker = ready_checker(robot_model, occupancy=occupancy)
    assert not checker.is_valid(extended)
    pair = checker.first_collision(extended)
    assert pair is not None and pair[0] in PINCHER_BODIES and pair[1] == "occupancy"
    message = checker.explain(extended)
    assert "occupied voxel at [" in message and "probe" in message
    # It names where: the probe it gives lies in the box (within a probe's reach of it).
    where = np.array(message.split("at [", 1)[1].split("]", 1)[0].split(", "), dtype=float)
    assert np.all(where >= pad - 0.03) and np.all(where <= pad + 0.03), (where, pad)
    assert checker.is_valid({"left_arm": dac.LEFT_ARM.folded})  # folded away from it
    assert ready_checker(robot_model).is_valid(extended)  # no map, no hit


@pytest.mark.parametrize("resolution", [0.02, 0.05])
def test_occupancy_probes_cover_every_link_within_half_a_voxel_diagonal(
    resolution: float,
) -> None:
    xml = """<mujoco><worldbody><body><joint/>
      <geom type="capsule" fromto="0 0 0 0.3 0.05 0.02" size="0.04"/>
      <geom type="box" size="0.05 0.02 0.03" pos="0.1 0 0" euler="0.3 0.2 0.1"/>
      <geom type="cylinder" size="0.06 0.012"/><geom type="sphere" size="0.01"/>
    </body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    rng = np.random.default_rng(0)
    for g in range(m.ngeom):
        probes = probe_points(m, g, resolution)
        R_BG = np.zeros(9)
        mujoco.mju_quat2Mat(R_BG, m.geom_quat[g])
        x_B = m.geom_pos[g] + rng.uniform(-1, 1, size=(5000, 3)) * m.geom_rbound[g]
        x_G = (x_B - m.geom_pos[g]) @ R_BG.reshape(3, 3)
        inside = geom_distance(int(m.geom_type[g]), m.geom_size[g], m.geom_rbound[g], x_G) == 0
        nearest, _ = cKDTree(probes).query(x_B[inside])
        assert nearest.max() <= math.sqrt(3) / 2 * resolution + 1e-9


# --- motion edges --------------------------------------------------------------------------


def test_check_motion_catches_a_thin_wall_at_one_degree_steps() -> None:
    checker = CollisionChecker(tiny_model(), arms=TINY_ARMS)
    q_a, q_b = np.array([0.0, 0.0]), np.array([math.pi / 2, 0.0])
    assert checker.is_valid({"arm": q_a}) and checker.is_valid({"arm": q_b})
    assert not checker.is_valid({"arm": [math.pi / 4, 0.0]})
    assert checker.first_collision({"arm": [math.pi / 4, 0.0]}) == ("link2", "wall")
    assert not checker.check_motion("arm", q_a, q_b)
    # 30° steps jump over the 2 mm wall (about ±4° wide for the 20 mm capsule at 0.35 m).
    assert checker.check_motion("arm", q_a, q_b, max_step_rad=math.radians(30))
    # A free edge of 0.5 rad is checked at ⌈0.5 / 1°⌉ = 29 states, none more than 1° apart.
    before = checker.checks
    assert checker.check_motion("arm", [-0.5, 0.0], [-1.0, 0.2])
    assert checker.checks - before == math.ceil(0.5 / math.radians(1.0))
    before = checker.checks
    assert checker.check_motion("arm", [-0.5, 0.0], [-1.0, 0.2], include_start=True)
    assert checker.checks - before == math.ceil(0.5 / math.radians(1.0)) + 1
    assert checker.motion_validity("arm")(q_a, q_b) is False


@pytest.mark.parametrize("wall_yaw_deg", [0.0, 20.0, 70.0, 90.0])
def test_check_motion_catches_an_oblique_thin_wall(wall_yaw_deg: float) -> None:
    """MuJoCo's capsule-box collider reports no contact while the capsule's axis passes
    through a thin box at an oblique angle, so some deep states pass; the shallow states at
    the wall's faces do not, and 1° steps land on them."""
    checker = CollisionChecker(tiny_model(wall_yaw_deg), arms=TINY_ARMS)
    assert not checker.check_motion("arm", [0.0, 0.0], [math.pi / 2, 0.0])
    assert not checker.check_motion("arm", [math.pi / 2, 0.0], [0.0, 0.0])


def test_finer_recheck_agrees_on_random_valid_edges(robot_model: mujoco.MjModel) -> None:
    checker = ready_checker(robot_model)
    rng = np.random.default_rng(7)
    lo, hi = np.array(dac.LEFT_ARM.lower), np.array(dac.LEFT_ARM.upper)
    valid = checker.arm_validity("left_arm")
    edges = 0
    while edges < 25:
        q_a = rng.uniform(lo, hi)
        q_b = q_a + rng.uniform(-0.6, 0.6, size=4)
        if not (np.all((q_b >= lo) & (q_b <= hi)) and valid(q_a) and valid(q_b)):
            continue
        edges += 1
        coarse = checker.check_motion("left_arm", q_a, q_b)
        fine = checker.check_motion("left_arm", q_a, q_b, max_step_rad=math.radians(0.25))
        assert coarse == fine, (q_a, q_b)


# --- culling and speed ---------------------------------------------------------------------


def test_environment_culling_never_hides_a_contact(lab: World) -> None:
    """Against an unculled reference on random configurations of all arms, lab world."""
    checker = CollisionChecker(lab.model)
    reference = CollisionChecker(lab.model, cull_environment=False)
    assert (checker.model.geom_contype == 0).sum() > (reference.model.geom_contype == 0).sum()
    rng = np.random.default_rng(11)
    for _ in range(300):
        q = {a: rng.uniform(*checker.joint_limits(a).T) for a in checker.arms}
        assert checker.contacts(q) == reference.contacts(q)
    assert lab.model.geom_contype.sum() == reference.model.geom_contype.sum()  # not modified

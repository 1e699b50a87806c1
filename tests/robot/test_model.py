"""The twin's robot model: Spot arm against the reference model, the dual-arm design constraints."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc
from locoharv.robot.model import robot_spec, standing_leg_angles
from locoharv.robot.sensor_constants import D435I


@pytest.fixture(scope="module")
def twin() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = robot_spec().compile()
    return model, mujoco.MjData(model)


def _set(model: mujoco.MjModel, data: mujoco.MjData, names: tuple[str, ...], q: np.ndarray) -> None:
    for name, value in zip(names, q):
        data.qpos[model.joint(name).qposadr[0]] = value


def test_spot_arm_wrist_matches_reference_model(twin, reference_dir) -> None:
    """1,000 random joint vectors: wr1 pose relative to the body equals the reference's."""
    ref = mujoco.MjModel.from_xml_path(str(reference_dir / "spot_mjcf" / "spot_arm.xml"))
    ref_data = mujoco.MjData(ref)
    model, data = twin
    rng = np.random.default_rng(0)
    lower = np.array([j.lower for j in sc.ARM_JOINTS])
    upper = np.array([j.upper for j in sc.ARM_JOINTS])
    # The reference's limits must be the ones in spot_constants.
    for j in sc.ARM_JOINTS:
        np.testing.assert_allclose(ref.joint(j.name).range, (j.lower, j.upper), atol=1e-5)
    for _ in range(1000):
        q = rng.uniform(lower, upper)
        ref_data.qpos[:] = 0.0
        ref_data.qpos[3] = 1.0  # freejoint at the origin, identity orientation: base fixed
        _set(ref, ref_data, sc.ARM_JOINT_NAMES, q)
        mujoco.mj_kinematics(ref, ref_data)
        _set(model, data, sc.ARM_JOINT_NAMES, q)
        mujoco.mj_kinematics(model, data)

        def rel(m, d):
            base, wr = m.body("body").id, m.body("arm_link_wr1").id
            R_WB = d.xmat[base].reshape(3, 3)
            p = R_WB.T @ (d.xpos[wr] - d.xpos[base])
            R = R_WB.T @ d.xmat[wr].reshape(3, 3)
            return p, R

        p_ref, R_ref = rel(ref, ref_data)
        p, R = rel(model, data)
        assert np.linalg.norm(p - p_ref) < 1e-6
        angle = np.arccos(np.clip((np.trace(R_ref.T @ R) - 1) / 2, -1, 1))
        assert angle < 1e-6


def test_dual_arm_mass_is_the_papers(twin) -> None:
    model, _ = twin
    mass = model.body_subtreemass[model.body("dual_arm_mount").id]
    assert abs(mass - dac.DUAL_ARM_MASS_TARGET_KG) <= 0.05
    assert mass < dac.SPOT_HAND_PAYLOAD_KG


def test_spot_arm_masses_and_efforts(twin) -> None:
    model, _ = twin
    for name, mass in sc.ARM_LINK_MASSES_KG.items():
        extra = D435I.mass_kg if name == "arm_link_wr1" else 0.0  # the camera rides on the wrist
        assert model.body(name).mass[0] == pytest.approx(mass + extra)
    for j in sc.ARM_JOINTS:
        np.testing.assert_allclose(model.actuator(j.name).forcerange, (-j.effort, j.effort))


def test_compiled_limits_are_the_constants_in_radians(twin) -> None:
    model, _ = twin
    for j in sc.ARM_JOINTS:
        np.testing.assert_allclose(model.joint(j.name).range, (j.lower, j.upper))
        np.testing.assert_allclose(model.actuator(j.name).ctrlrange, (j.lower, j.upper))
    for design in (dac.LEFT_ARM, dac.RIGHT_ARM):
        for jd in design.joints:
            np.testing.assert_allclose(model.joint(jd.name).range, (jd.lower, jd.upper))
            np.testing.assert_allclose(model.actuator(jd.name).ctrlrange, (jd.lower, jd.upper))


def test_first_joints_are_tandem_servos(twin) -> None:
    model, _ = twin
    for design in (dac.LEFT_ARM, dac.RIGHT_ARM):
        first, second = design.joints[0], design.joints[1]
        assert first.servos == 2
        t1 = model.actuator(first.name).forcerange[1]
        t2 = model.actuator(second.name).forcerange[1]
        assert t1 == pytest.approx(2 * dac.SERVO.stall_torque)
        assert t2 == pytest.approx(dac.SERVO.stall_torque)


def test_servo_ranges_fit_the_lx16a(twin) -> None:
    for design in (dac.LEFT_ARM, dac.RIGHT_ARM):
        for j in design.joints:
            assert j.upper - j.lower <= dac.SERVO.range + 1e-9


def test_standing_feet_touch_the_ground(twin) -> None:
    model, data = twin
    data.qpos[:] = model.qpos0  # the base standing at the origin, every joint at 0
    mujoco.mj_kinematics(model, data)
    _, kn = standing_leg_angles()
    assert -2.8 < kn < -0.25
    for leg in ("fl", "fr", "hl", "hr"):
        g = model.geom(f"{leg}_foot").id
        bottom = data.geom_xpos[g][2] - model.geom_size[g][0]
        assert bottom == pytest.approx(0.0, abs=1e-9)


def _contacts(model, data) -> list[tuple[str, str]]:
    mujoco.mj_forward(model, data)
    return [(model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[: data.ncon]]


def test_folded_pose_points_to_the_rear_and_clears_spot(twin) -> None:
    """(a) of the design: folded arms point backwards and touch nothing, arm stretched or ready."""
    model, data = twin
    for arm_q in (np.zeros(6), np.array(sc.ARM_READY_Q)):
        data.qpos[:] = model.qpos0
        _set(model, data, sc.ARM_JOINT_NAMES, arm_q)
        for design in (dac.LEFT_ARM, dac.RIGHT_ARM):
            _set(model, data, design.joint_names, np.array(design.folded))
        _set(model, data, ("right_roll",), np.array([dac.CAGE_FOLDED_ROLL_RAD]))
        assert _contacts(model, data) == []
        hand = data.site("hand")
        R_WM = hand.xmat.reshape(3, 3)
        for site in ("left_ee", "right_ee"):
            tip_M = R_WM.T @ (data.site(site).xpos - hand.xpos)
            assert tip_M[0] < -0.2, f"{site} should point to the rear of the mount"


def test_the_carry_fold_keeps_the_cage_level_and_eases_right_j2(twin) -> None:
    """Folded with a fruit, the right arm lowers its link: the ring stays as level as in the
    plain fold, and gravity loads right_j2 less (it stalled there in the twin)."""
    model, data = twin
    adr = [model.joint(j.name).qposadr[0] for j in dac.RIGHT_ARM.joints]
    dof = model.joint("right_j2").dofadr[0]
    ring, load = {}, {}
    for name, q in (("folded", dac.RIGHT_ARM.folded), ("carry", dac.RIGHT_ARM_CARRY_Q)):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = q
        mujoco.mj_forward(model, data)
        ring[name] = data.xmat[model.body("right_ring").id].reshape(3, 3)[:, 2].copy()
        load[name] = abs(float(data.qfrc_bias[dof]))
    np.testing.assert_allclose(ring["carry"], ring["folded"], atol=1e-6)
    assert load["carry"] < 0.95 * load["folded"]

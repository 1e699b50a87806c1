"""The exported robot description (robot/export.py) read back by other tools: URDF through
yourdfpy and MuJoCo's URDF reader, MJCF through MuJoCo, all against the twin and the closed form."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest

from locoharv.cli import main
from locoharv.robot.export import (
    CAMERA_FRAMES,
    MJCF_FILENAME,
    OPTICAL_SUFFIX,
    SITE_FRAMES,
    URDF_FILENAME,
    export_mjcf,
    export_urdf,
    rpy_from_quat,
    write_urdf,
)
from locoharv.robot.model import BASE_JOINT, ROBOT_ACTUATORS, robot_spec
from locoharv.robot.spec import LOCOHARV3
from locoharv.robot.transforms import matrix_from_quat, pose, rotation_angle

yourdfpy = pytest.importorskip("yourdfpy")

N_CONFIGS = 200
TOL_M = 1e-9  # position tolerance [m]
TOL_RAD = 1e-9  # rotation tolerance [rad]
# The end frames of the three arms, by arm.
END_FRAMES = {"spot_arm": "hand", "left_arm": "left_ee", "right_arm": "right_ee"}


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export")
    assert export_urdf(out) == out / URDF_FILENAME
    assert export_mjcf(out) == out / MJCF_FILENAME
    return out


@pytest.fixture(scope="module")
def twin() -> mujoco.MjModel:
    return robot_spec().compile()


@pytest.fixture(scope="module")
def urdf(out_dir):
    return yourdfpy.URDF.load(
        str(out_dir / URDF_FILENAME), load_meshes=False, build_collision_scene_graph=False
    )


def _mimic_free_joints(model: mujoco.MjModel) -> list[str]:
    """Every hinge and slide joint of the twin but those an equality couples to another."""
    followers = {model.joint(model.eq_obj1id[e]).name for e in range(model.neq)}
    names = [model.joint(j).name for j in range(model.njnt)]
    return [n for n in names if n != BASE_JOINT and n not in followers]


def _random_configs(model: mujoco.MjModel, n: int) -> list[dict[str, float]]:
    """``n`` configurations within the joint limits, by joint name (drivers only)."""
    rng = np.random.default_rng(20)
    names = _mimic_free_joints(model)
    lo = np.array([model.joint(n).range[0] for n in names])
    hi = np.array([model.joint(n).range[1] for n in names])
    return [dict(zip(names, rng.uniform(lo, hi))) for _ in range(n)]


def _set_qpos(model: mujoco.MjModel, data: mujoco.MjData, cfg: dict[str, float]) -> None:
    """Put ``cfg`` into ``data`` with the coupled joints where their equalities hold them
    (MuJoCo's kinematics alone does not enforce them); a free base at the origin."""
    data.qpos[:] = model.qpos0
    for e in range(model.neq):
        c0, c1 = model.eq_data[e, :2]
        leader = model.joint(model.eq_obj2id[e]).name
        data.qpos[model.jnt_qposadr[model.eq_obj1id[e]]] = c0 + c1 * cfg[leader]
    for name, value in cfg.items():
        data.qpos[model.joint(name).qposadr[0]] = value
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, BASE_JOINT) >= 0:
        adr = model.joint(BASE_JOINT).qposadr[0]
        data.qpos[adr : adr + 7] = [0, 0, 0, 1, 0, 0, 0]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)  # the cameras' poses


def _errors(X_a: np.ndarray, X_b: np.ndarray) -> tuple[float, float]:
    """Position [m] and rotation [rad] differences of two poses."""
    dp = float(np.linalg.norm(X_a[:3, 3] - X_b[:3, 3]))
    return dp, float(rotation_angle(X_a[:3, :3].T @ X_b[:3, :3]))


def _twin_frame(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> np.ndarray:
    """Pose of a site or camera in the world [m] (= the body frame, base at the origin)."""
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name) >= 0:
        s = model.site(name).id
        return pose(data.site_xmat[s].reshape(3, 3), data.site_xpos[s])
    c = model.camera(name).id
    return pose(data.cam_xmat[c].reshape(3, 3), data.cam_xpos[c])


# ---------------------------------------------------------------------------------- URDF
def test_urdf_is_valid_and_names_the_twin(urdf, twin) -> None:
    assert urdf.validate()
    assert urdf.base_link == "body"
    bodies = {twin.body(b).name for b in range(1, twin.nbody)}
    frames = {*SITE_FRAMES, *CAMERA_FRAMES, *(c + OPTICAL_SUFFIX for c in CAMERA_FRAMES)}
    assert set(urdf.link_map) == bodies | frames
    moving = {twin.joint(j).name for j in range(twin.njnt)} - {BASE_JOINT}
    assert {j.name for j in urdf.robot.joints if j.type != "fixed"} == moving
    for arm, joints in LOCOHARV3.arms.items():
        assert set(joints) <= set(urdf.actuated_joint_names), arm


def test_urdf_fk_of_all_three_arms_matches_the_closed_form(urdf, twin) -> None:
    """Over 200 random configurations: hand = M (Spot arm in B), left_ee and right_ee in B
    (X_BM · the small arm's chain in M), and the camera and LiDAR frames against the twin."""
    data = mujoco.MjData(twin)
    chains = {arm: LOCOHARV3.chain(arm) for arm in END_FRAMES}
    worst = {"m": 0.0, "rad": 0.0}

    def check(X_a: np.ndarray, X_b: np.ndarray) -> None:
        dp, dr = _errors(X_a, X_b)
        worst["m"], worst["rad"] = max(worst["m"], dp), max(worst["rad"], dr)

    for cfg in _random_configs(twin, N_CONFIGS):
        urdf.update_cfg(cfg)
        q = {arm: [cfg[j] for j in chain.joint_names] for arm, chain in chains.items()}
        X_BM = chains["spot_arm"].fk(q["spot_arm"])
        check(urdf.get_transform("hand", "body"), X_BM)
        for arm in ("left_arm", "right_arm"):
            X_B_ee = X_BM @ chains[arm].fk(q[arm])
            check(urdf.get_transform(END_FRAMES[arm], "body"), X_B_ee)
        _set_qpos(twin, data, cfg)
        for frame in (*SITE_FRAMES, *CAMERA_FRAMES):
            check(urdf.get_transform(frame, "body"), _twin_frame(twin, data, frame))
    assert worst["m"] <= TOL_M and worst["rad"] <= TOL_RAD, worst


def test_a_variant_harvester_exports_its_own_geometry(tmp_path: Path) -> None:
    """A variant (the mount 5 cm further out) is another value, and its URDF follows it."""
    variant = dataclasses.replace(LOCOHARV3, mount_in_wrist_m=(0.24557, 0.0, 0.01))
    robot = yourdfpy.URDF.load(str(export_urdf(tmp_path, variant)), load_meshes=False)
    chain = variant.chain("spot_arm")
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.uniform(chain.lower, chain.upper)
        robot.update_cfg(dict(zip(chain.joint_names, q)))
        dp, dr = _errors(robot.get_transform("hand", "body"), chain.fk(q))
        assert dp <= TOL_M and dr <= TOL_RAD


def test_urdf_optical_frames_look_along_the_camera(urdf) -> None:
    for cam in CAMERA_FRAMES:
        X = urdf.get_transform(cam + OPTICAL_SUFFIX, cam)
        np.testing.assert_allclose(X[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-15)
        np.testing.assert_array_equal(X[:3, 3], 0.0)


def test_urdf_masses_inertias_and_limits_are_the_twins_exactly(urdf, twin) -> None:
    speed = {a.joint: a.speed for a in ROBOT_ACTUATORS}
    effort = {
        twin.joint(twin.actuator_trnid[a, 0]).name: twin.actuator_forcerange[a, 1]
        for a in range(twin.nu)
    }
    total = 0.0
    for b in range(1, twin.nbody):
        link = urdf.link_map[twin.body(b).name]
        assert link.inertial.mass == twin.body_mass[b]
        total += link.inertial.mass
        np.testing.assert_array_equal(link.inertial.origin[:3, 3], twin.body_ipos[b])
        R = link.inertial.origin[:3, :3]
        np.testing.assert_allclose(R, matrix_from_quat(twin.body_iquat[b]), atol=1e-15)
        np.testing.assert_array_equal(np.diag(link.inertial.inertia), twin.body_inertia[b])
    assert total == pytest.approx(twin.body_subtreemass[twin.body("body").id], abs=1e-12)
    for j in range(1, twin.njnt):
        name = twin.joint(j).name
        joint = urdf.joint_map[name]
        driver = joint.mimic.joint if joint.mimic else name
        assert (joint.limit.lower, joint.limit.upper) == tuple(twin.jnt_range[j]), name
        assert joint.limit.effort == effort[driver] and joint.limit.velocity == speed[driver]
        np.testing.assert_array_equal(joint.axis, twin.jnt_axis[j])
        body = twin.jnt_bodyid[j]
        np.testing.assert_array_equal(joint.origin[:3, 3], twin.body_pos[body])
        np.testing.assert_allclose(
            joint.origin[:3, :3], matrix_from_quat(twin.body_quat[body]), atol=1e-15
        )
        # yourdfpy keeps <dynamics> as the attribute strings
        assert float(joint.dynamics.damping) == twin.dof_damping[twin.jnt_dofadr[j]]


def test_urdf_geoms_are_the_twins_primitives(urdf, twin) -> None:
    """Every geom is a collision element of its body's link, at the geom's pose, its size the
    twin's (a capsule: its cylinder, plus two end spheres)."""
    for g in range(twin.ngeom):
        if twin.geom_bodyid[g] == 0:
            continue  # the floor
        name = twin.geom(g).name
        by_name = {c.name: c for c in urdf.link_map[twin.body(twin.geom_bodyid[g]).name].collisions}
        c = by_name[name]
        np.testing.assert_array_equal(c.origin[:3, 3], twin.geom_pos[g])
        R = matrix_from_quat(twin.geom_quat[g])
        np.testing.assert_allclose(c.origin[:3, :3], R, atol=1e-15)
        size, kind = twin.geom_size[g], twin.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            np.testing.assert_array_equal(c.geometry.box.size, 2 * size)
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            assert c.geometry.sphere.radius == size[0]
        else:
            assert (c.geometry.cylinder.radius, c.geometry.cylinder.length) == (
                size[0],
                2 * size[1],
            )
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            for k, sign in enumerate((-1, 1)):
                cap = by_name[f"{name}_cap{k}"]
                end = twin.geom_pos[g] + sign * size[1] * R[:, 2]
                np.testing.assert_allclose(cap.origin[:3, 3], end, atol=1e-15)
                assert cap.geometry.sphere.radius == size[0]


def test_a_mesh_is_written_as_stl_beside_the_urdf(tmp_path: Path) -> None:
    """The twin has no meshes; a model with one gets ``meshes/<name>.stl``, which yourdfpy
    loads to MuJoCo's own (float32) vertices."""
    model = mujoco.MjSpec.from_string(
        """<mujoco><asset><mesh name="wedge" vertex="0 0 0  0.2 0 0  0 0.1 0  0 0 0.3"/></asset>
        <worldbody><body name="body"><freejoint/><geom type="mesh" mesh="wedge"/></body>
        </worldbody></mujoco>"""
    ).compile()
    path = write_urdf(model, tmp_path, name="wedge")
    robot = yourdfpy.URDF.load(str(path), build_collision_scene_graph=False)
    (visual,) = robot.link_map["body"].visuals
    assert visual.geometry.mesh.filename == "meshes/wedge.stl"
    mesh = robot.scene.geometry[next(iter(robot.scene.geometry))]
    assert sorted(map(tuple, mesh.vertices)) == sorted(map(tuple, model.mesh_vert))
    np.testing.assert_array_equal(visual.origin[:3, 3], model.geom_pos[0])
    assert robot.link_map["body"].inertial.mass == model.body_mass[1]


def test_rpy_is_exact_at_gimbal_lock() -> None:
    """A capsule along x is a quarter turn about y: pitch π/2, where asin loses digits."""
    quat = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
    r, p, y = rpy_from_quat(quat)
    assert (r, y) == (0.0, 0.0) and p == pytest.approx(np.pi / 2, abs=1e-15)


def test_mujoco_reads_the_urdf_as_the_twin(out_dir, twin) -> None:
    """MuJoCo's own URDF reader: masses and ranges exactly, FK of every frame to 1e-9."""
    model = mujoco.MjModel.from_xml_path(str(out_dir / URDF_FILENAME))
    for b in range(1, twin.nbody):
        assert model.body(twin.body(b).name).mass[0] == twin.body_mass[b]
    assert model.body("body").subtreemass[0] == pytest.approx(
        twin.body_subtreemass[twin.body("body").id], abs=1e-12
    )
    for j in range(1, twin.njnt):
        name = twin.joint(j).name
        np.testing.assert_array_equal(model.joint(name).range, twin.jnt_range[j])
    assert model.neq == twin.neq  # the <mimic> couplings became joint equalities
    d_urdf, d_twin = mujoco.MjData(model), mujoco.MjData(twin)
    frames = (*SITE_FRAMES, *CAMERA_FRAMES)
    worst = 0.0
    for cfg in _random_configs(twin, N_CONFIGS):
        _set_qpos(model, d_urdf, cfg)
        _set_qpos(twin, d_twin, cfg)
        for frame in frames:
            b = model.body(frame).id
            X = pose(d_urdf.xmat[b].reshape(3, 3), d_urdf.xpos[b])
            worst = max(worst, *_errors(X, _twin_frame(twin, d_twin, frame)))
        for b in range(1, twin.nbody):
            ours = model.body(twin.body(b).name).id
            worst = max(worst, float(np.abs(d_urdf.xpos[ours] - d_twin.xpos[b]).max()))
    assert worst <= TOL_M, worst


# ---------------------------------------------------------------------------------- MJCF
def test_mjcf_compiles_to_the_twin(out_dir, twin) -> None:
    """Same counts, and every number of the compiled model equal (to 1e-9, in fact exactly),
    but entries the XML cannot hold: a joint equality's unused weld torque scale and a
    site's unused size entries."""
    model = mujoco.MjModel.from_xml_path(str(out_dir / MJCF_FILENAME))
    for count in ("nbody", "njnt", "ngeom", "nsite", "ncam", "nu", "neq", "nq", "nv"):
        assert getattr(model, count) == getattr(twin, count), count
    np.testing.assert_array_equal(model.body_mass, twin.body_mass)
    unused = {"eq_data": np.s_[:, :5], "site_size": np.s_[:, :1]}
    for field in dir(twin):
        ours = getattr(twin, field, None)
        if field.startswith("_") or not isinstance(ours, np.ndarray) or ours.dtype.kind != "f":
            continue
        theirs = getattr(model, field)
        sl = unused.get(field, np.s_[...])
        np.testing.assert_allclose(theirs[sl], ours[sl], atol=1e-9, rtol=0, err_msg=field)


def test_mjcf_fk_matches_the_twin(out_dir, twin) -> None:
    model = mujoco.MjModel.from_xml_path(str(out_dir / MJCF_FILENAME))
    d_mjcf, d_twin = mujoco.MjData(model), mujoco.MjData(twin)
    for cfg in _random_configs(twin, N_CONFIGS):
        _set_qpos(model, d_mjcf, cfg)
        _set_qpos(twin, d_twin, cfg)
        for field in ("xpos", "xmat", "site_xpos", "site_xmat", "cam_xpos", "cam_xmat"):
            np.testing.assert_allclose(
                getattr(d_mjcf, field), getattr(d_twin, field), atol=TOL_M, rtol=0
            )


# ----------------------------------------------------------------------------------- CLI
def test_cli_exports_a_urdf_yourdfpy_reads(tmp_path: Path, capsys) -> None:
    out = tmp_path / "description"
    assert main(["twin", "export", "--format", "urdf", "--out", str(out)]) == 0
    robot = yourdfpy.URDF.load(str(out / URDF_FILENAME), load_meshes=False)
    assert robot.validate() and robot.base_link == "body"
    assert capsys.readouterr().out.startswith("wrote")


def test_cli_exports_mjcf(tmp_path: Path) -> None:
    assert main(["twin", "export", "--format", "mjcf", "--out", str(tmp_path)]) == 0
    assert mujoco.MjModel.from_xml_path(str(tmp_path / MJCF_FILENAME)).nbody > 1


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--format", "sdf", "--out", "{tmp}/x"], "invalid choice: 'sdf'"),
        (["--format", "urdf", "--out", "{tmp}/a_file/x"], "--out"),
    ],
    ids=["bad-format", "unwritable-out"],
)
def test_cli_bad_input_is_one_error_line(tmp_path: Path, capsys, argv, expected) -> None:
    (tmp_path / "a_file").write_text("not a directory")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["twin", "export", *argv]) == 2
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    errors = [
        line for line in captured.err.splitlines() if line.startswith("error") or ": error" in line
    ]
    assert len(errors) == 1 and expected in errors[0], captured.err
    assert not (tmp_path / "x").exists()

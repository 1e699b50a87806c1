"""LocoHarv-3 for other tools: the twin's robot written as URDF and as standalone MJCF.

Both files are written from the compiled twin (:func:`~locoharv.robot.model.robot_spec`), so
their numbers are the twin's own, at full double precision (Python's shortest round-trip
``repr``): body poses, joint axes and ranges, geom sizes and poses, masses and inertias.

**URDF** (:func:`export_urdf`). One link per MuJoCo body, named as the body, and one joint per
body joint, named as in ``spot_constants`` / ``dual_arm_constants`` (``arm_sh0`` … ``arm_wr1``,
``left_j1`` … ``left_j4``, ``left_pincher``, ``right_j1`` … ``right_j3``, ``right_roll``,
``right_finger0`` …); a body without a joint (``dual_arm_mount``) hangs on a fixed joint
``<child>_joint``.

- Floating base: the root link is ``body`` (Spot's body frame B) and there is no ``world``
  link. The twin's free joint ``base`` has no URDF form; a reader adds its own floating joint
  (Pinocchio's free flyer, a ROS ``odom -> body`` transform) or, as MuJoCo's URDF reader does,
  welds ``body`` to the world at the origin.
- Joint limits: ``lower``/``upper`` as the twin's ranges [rad or m]; ``effort`` the twin's
  actuator force limit on the joint [N·m or N]; ``velocity`` the servo speed limit
  (``model.ROBOT_ACTUATORS``) [rad/s or m/s]; ``<dynamics damping friction>`` the twin's joint
  damping and friction loss. Joints the twin couples by a joint equality (the pincher's second
  rack ``left_pincher_b``, cage fingers 1 and 2) are ``<mimic>`` joints of their driver, with
  its effort and velocity limits. Rotor armature has no URDF form and is left out.
- Inertials: each link's mass [kg], centre of mass and principal inertia [kg·m²] with the
  principal axes as the inertial origin's ``rpy``, exactly the compiled body's.
- Geometry: every geom of the body as both ``<visual>`` and ``<collision>`` (named as the geom),
  boxes, cylinders and spheres as themselves; URDF has no capsule, so a capsule is a cylinder
  of its length (``<geom>``) with a sphere at each end (``<geom>_cap0``, ``<geom>_cap1``), the
  same solid. A mesh geom would be written as ``meshes/<mesh>.stl`` beside the URDF; the
  twin has none, so its URDF is primitives only and no mesh files are written.
- A ``<mujoco><compiler fusestatic="false"/></mujoco>`` element, so that MuJoCo's URDF reader
  keeps the fixed frame links below as bodies (other readers ignore it).
- Frames: the twin's sites ``hand`` (= the mount frame M), ``left_ee``, ``right_ee``, ``lidar``
  and cameras ``wrist_color``, ``wrist_depth`` are massless links on fixed joints
  ``<frame>_joint``. The camera links keep MuJoCo's camera axes (looking along −z, image up
  +y); each has a child ``<camera>_optical_frame`` in the ROS optical convention (z forward,
  x right, y down), rotated by π about x.

**MJCF** (:func:`export_mjcf`). MuJoCo's own writer (``MjSpec.to_xml``) on the robot's spec
(robot on its floor, with actuators and equalities), whose 6 significant digits are then
replaced by the compiled model's full-precision values, attribute by attribute.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np

from locoharv.robot.model import ROBOT_ACTUATORS, robot_spec
from locoharv.robot.spec import LOCOHARV3, HarvesterSpec
from locoharv.robot.transforms import matrix_from_quat

__all__ = [
    "CAMERA_FRAMES",
    "MESH_DIR",
    "MJCF_FILENAME",
    "OPTICAL_SUFFIX",
    "SITE_FRAMES",
    "URDF_FILENAME",
    "export_mjcf",
    "export_urdf",
    "mesh_stl",
    "mjcf_string",
    "rpy_from_quat",
    "urdf_element",
    "urdf_string",
    "write_urdf",
]

URDF_FILENAME = "locoharv3.urdf"  # the model's name, locoharv3, as the file's
MESH_DIR = "meshes"
MJCF_FILENAME = "locoharv3.xml"
SITE_FRAMES: tuple[str, ...] = ("hand", "left_ee", "right_ee", "lidar")
CAMERA_FRAMES: tuple[str, ...] = ("wrist_color", "wrist_depth")
OPTICAL_SUFFIX = "_optical_frame"
# MuJoCo camera (x right, y up, looking along −z) to ROS optical (x right, y down, z forward).
_OPTICAL_RPY = (math.pi, 0.0, 0.0)
# |cos(pitch)| below which an rpy is at gimbal lock and its yaw is set to zero.
_GIMBAL_EPS = 1e-12


def _fmt(values: object) -> str:
    """Numbers as the shortest strings that parse back to the same doubles."""
    # + 0.0 turns -0.0 into 0.0
    return " ".join(repr(float(v) + 0.0) for v in np.atleast_1d(np.asarray(values, dtype=float)))


def rpy_from_quat(quat: np.ndarray) -> tuple[float, float, float]:
    """URDF's fixed-axis roll, pitch, yaw [rad] of a unit quaternion (w, x, y, z):
    R = R_z(yaw) R_y(pitch) R_x(roll). The pitch is taken with ``atan2`` (well conditioned near
    ±π/2, where ``asin`` would lose half the digits); at gimbal lock the yaw is zero."""
    R = matrix_from_quat(quat)
    c = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], c)
    if c > _GIMBAL_EPS:
        return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])
    return math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0


def _origin(parent: ET.Element, pos: np.ndarray, quat: np.ndarray | None = None) -> None:
    rpy = (0.0, 0.0, 0.0) if quat is None else rpy_from_quat(quat)
    ET.SubElement(parent, "origin", xyz=_fmt(pos), rpy=_fmt(rpy))


# --------------------------------------------------------------------------------- URDF
def _robot_bodies(model: mujoco.MjModel, root: str) -> list[int]:
    """Ids of ``root`` and its subtree, parents before children (MuJoCo's body order)."""
    root_id = model.body(root).id
    ids = [root_id]
    for b in range(root_id + 1, model.nbody):
        if model.body_parentid[b] in ids:
            ids.append(b)
    return ids


def _add_geoms(link: ET.Element, model: mujoco.MjModel, body: int) -> None:
    for g in range(model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body]):
        name = model.geom(g).name
        kind = mujoco.mjtGeom(model.geom_type[g])
        size, pos, quat = model.geom_size[g], model.geom_pos[g], model.geom_quat[g]
        radius = {"radius": _fmt(size[0])}
        # (part name, origin in the link, URDF geometry tag, its attributes)
        parts: list[tuple[str, np.ndarray, str, dict[str, str]]]
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            parts = [(name, pos, "box", {"size": _fmt(2 * size)})]
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            parts = [(name, pos, "sphere", radius)]
        elif kind in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
            half = size[1]
            parts = [(name, pos, "cylinder", {**radius, "length": _fmt(2 * half)})]
            if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                z = matrix_from_quat(quat)[:, 2]  # the capsule's axis in the link
                for k, sign in enumerate((-1.0, 1.0)):
                    parts.append((f"{name}_cap{k}", pos + sign * half * z, "sphere", radius))
        elif kind == mujoco.mjtGeom.mjGEOM_MESH:
            parts = [(name, pos, "mesh", {"filename": _mesh_file(model, model.geom_dataid[g])})]
        else:
            raise ValueError(
                f"geom {name!r}: type {kind.name} has no URDF form "
                "(the exporter writes boxes, spheres, cylinders, capsules and meshes)"
            )
        rgba = _fmt(model.geom_rgba[g].astype(float).round(6))  # float32 in the model
        for part, p, tag, attrib in parts:
            for element in ("visual", "collision"):
                e = ET.SubElement(link, element, name=part)
                _origin(e, p, quat)
                ET.SubElement(ET.SubElement(e, "geometry"), tag, attrib)
                if element == "visual":
                    ET.SubElement(ET.SubElement(e, "material", name=part), "color", rgba=rgba)


def _add_inertial(link: ET.Element, model: mujoco.MjModel, body: int) -> None:
    inertial = ET.SubElement(link, "inertial")
    _origin(inertial, model.body_ipos[body], model.body_iquat[body])
    ET.SubElement(inertial, "mass", value=_fmt(model.body_mass[body]))
    ixx, iyy, izz = model.body_inertia[body]
    ET.SubElement(
        inertial,
        "inertia",
        ixx=_fmt(ixx),
        ixy="0.0",
        ixz="0.0",
        iyy=_fmt(iyy),
        iyz="0.0",
        izz=_fmt(izz),
    )


def _joint_limits(model: mujoco.MjModel) -> dict[str, tuple[float, float]]:
    """Effort [N·m or N] and velocity [rad/s or m/s] limits of the actuated joints: the
    actuator's force limit times its gear, and its servo's speed limit."""
    speed = {a.name: a.speed for a in ROBOT_ACTUATORS}
    limits: dict[str, tuple[float, float]] = {}
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        joint = model.joint(model.actuator_trnid[a, 0]).name
        effort = abs(model.actuator_gear[a, 0]) * float(
            np.max(np.abs(model.actuator_forcerange[a]))
        )
        name = model.actuator(a).name
        if name not in speed:
            raise ValueError(f"actuator {name!r}: no speed limit in model.ROBOT_ACTUATORS")
        limits[joint] = (effort, speed[name])
    return limits


def _mimics(model: mujoco.MjModel) -> dict[str, tuple[str, float, float]]:
    """Joints coupled by a joint equality q = c0 + c1 q_driver: follower -> (driver, c1, c0)."""
    out = {}
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
            continue
        c = model.eq_data[e, :5]
        if np.any(c[2:] != 0.0):
            raise ValueError(f"equality {e}: a nonlinear joint coupling has no URDF mimic")
        follower = model.joint(model.eq_obj1id[e]).name
        out[follower] = (model.joint(model.eq_obj2id[e]).name, float(c[1]), float(c[0]))
    return out


def _add_joint(
    robot: ET.Element,
    model: mujoco.MjModel,
    body: int,
    limits: dict[str, tuple[float, float]],
    mimics: dict[str, tuple[str, float, float]],
) -> None:
    child = model.body(body).name
    parent = model.body(model.body_parentid[body]).name
    njnt = model.body_jntnum[body]
    if njnt > 1:
        raise ValueError(f"body {child!r} has {njnt} joints; a URDF link has one")
    if njnt == 0:
        joint = ET.SubElement(robot, "joint", name=f"{child}_joint", type="fixed")
    else:
        j = model.body_jntadr[body]
        name = model.joint(j).name
        kinds = {mujoco.mjtJoint.mjJNT_HINGE: "revolute", mujoco.mjtJoint.mjJNT_SLIDE: "prismatic"}
        kind = mujoco.mjtJoint(model.jnt_type[j])
        if kind not in kinds or not model.jnt_limited[j]:
            raise ValueError(f"joint {name!r}: only limited hinge and slide joints are exported")
        if np.any(model.jnt_pos[j] != 0.0):
            raise ValueError(f"joint {name!r} is off its body's origin; URDF puts it there")
        joint = ET.SubElement(robot, "joint", name=name, type=kinds[kind])
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    _origin(joint, model.body_pos[body], model.body_quat[body])
    if njnt == 0:
        return
    ET.SubElement(joint, "axis", xyz=_fmt(model.jnt_axis[j]))
    driver = mimics.get(name, (name, 1.0, 0.0))
    if driver[0] not in limits:
        raise ValueError(f"joint {name!r} has no actuator, so no effort and velocity limits")
    effort, velocity = limits[driver[0]]
    lower, upper = model.jnt_range[j]
    ET.SubElement(
        joint,
        "limit",
        lower=_fmt(lower),
        upper=_fmt(upper),
        effort=_fmt(effort),
        velocity=_fmt(velocity),
    )
    dof = model.jnt_dofadr[j]
    ET.SubElement(
        joint,
        "dynamics",
        damping=_fmt(model.dof_damping[dof]),
        friction=_fmt(model.dof_frictionloss[dof]),
    )
    if name in mimics:
        ET.SubElement(
            joint, "mimic", joint=driver[0], multiplier=_fmt(driver[1]), offset=_fmt(driver[2])
        )


def _add_frame(
    robot: ET.Element,
    name: str,
    parent: str,
    pos: np.ndarray,
    quat: np.ndarray | None,
    rpy: tuple[float, float, float] | None = None,
) -> None:
    ET.SubElement(robot, "link", name=name)
    joint = ET.SubElement(robot, "joint", name=f"{name}_joint", type="fixed")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=name)
    if rpy is None:
        _origin(joint, pos, quat)
    else:
        ET.SubElement(joint, "origin", xyz=_fmt(pos), rpy=_fmt(rpy))


def urdf_element(model: mujoco.MjModel, root: str = "body", name: str = "locoharv3") -> ET.Element:
    """The URDF ``<robot>`` of the subtree of body ``root`` of a compiled ``model``.

    Raises:
        ValueError: the model holds something URDF cannot say (a body with several joints, a
            ball joint, a joint off its body's origin, a plane or height field, a nonlinear
            coupling) or an unactuated, uncoupled joint (it would have no effort limit).
    """
    robot = ET.Element("robot", name=name)
    robot.append(
        ET.Comment(
            " Written by locoharv.robot.export from the compiled MuJoCo twin; the root link "
            "'body' is a floating base (the twin's free joint 'base'). "
        )
    )
    # MuJoCo's URDF reader fuses fixed links into their parents unless told not to: keep the
    # frames. Other readers ignore the element.
    ET.SubElement(ET.SubElement(robot, "mujoco"), "compiler", fusestatic="false")
    bodies = _robot_bodies(model, root)
    limits, mimics = _joint_limits(model), _mimics(model)
    for b in bodies:
        link = ET.SubElement(robot, "link", name=model.body(b).name)
        _add_inertial(link, model, b)
        _add_geoms(link, model, b)
    for b in bodies[1:]:
        _add_joint(robot, model, b, limits, mimics)
    for s in range(model.nsite):
        if model.site_bodyid[s] in bodies:
            parent = model.body(model.site_bodyid[s]).name
            _add_frame(robot, model.site(s).name, parent, model.site_pos[s], model.site_quat[s])
    for c in range(model.ncam):
        if model.cam_bodyid[c] in bodies:
            cam = model.camera(c).name
            parent = model.body(model.cam_bodyid[c]).name
            _add_frame(robot, cam, parent, model.cam_pos[c], model.cam_quat[c])
            _add_frame(robot, cam + OPTICAL_SUFFIX, cam, np.zeros(3), None, _OPTICAL_RPY)
    return robot


def _mesh_file(model: mujoco.MjModel, mesh: int) -> str:
    """The URDF file name of a mesh, relative to the URDF's directory."""
    return f"{MESH_DIR}/{model.mesh(mesh).name or f'mesh{mesh}'}.stl"


def mesh_stl(model: mujoco.MjModel, mesh: int) -> bytes:
    """A compiled mesh as binary STL, in the frame MuJoCo moved it to (its geom's pos and quat
    put it on the link). STL holds float32, as MuJoCo's ``mesh_vert`` does: nothing is lost."""
    v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    vert = model.mesh_vert[v0 : v0 + nv].astype(np.float64)
    tri = vert[model.mesh_face[f0 : f0 + nf]]  # (nf, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    record = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rows = np.zeros(nf, dtype=record)
    rows["n"], rows["v"] = normal, tri
    header = b"locoharv.robot.export".ljust(80, b" ")
    return header + np.uint32(nf).tobytes() + rows.tobytes()


def _urdf_text(robot: ET.Element) -> str:
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def urdf_string(spec: HarvesterSpec = LOCOHARV3) -> str:
    """The URDF of the twin of ``spec`` (default LocoHarv-3), as text (module docstring)."""
    mj_spec = robot_spec(harvester=spec)
    return _urdf_text(urdf_element(mj_spec.compile(), spec.root_body, name=mj_spec.modelname))


def write_urdf(
    model: mujoco.MjModel, path: str | Path, root: str = "body", name: str = "robot"
) -> Path:
    """Write the URDF of the subtree of ``root`` of a compiled ``model`` as ``<name>.urdf`` into
    the directory ``path`` (created if missing), with its meshes as ``meshes/*.stl`` if it has
    any; returns the URDF's path."""
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    robot = urdf_element(model, root, name)
    bodies = _robot_bodies(model, root)
    meshes = {
        int(model.geom_dataid[g])
        for g in range(model.ngeom)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and model.geom_bodyid[g] in bodies
    }
    for mesh in sorted(meshes):
        file = out / _mesh_file(model, mesh)
        file.parent.mkdir(exist_ok=True)
        file.write_bytes(mesh_stl(model, mesh))
    file = out / f"{name}.urdf"
    file.write_text(_urdf_text(robot))
    return file


def export_urdf(path: str | Path, spec: HarvesterSpec = LOCOHARV3) -> Path:
    """Write the twin of ``spec`` as ``locoharv3.urdf`` into the directory ``path`` (created if
    missing); returns the file's path. Contents: the module docstring."""
    mj_spec = robot_spec(harvester=spec)
    return write_urdf(mj_spec.compile(), path, spec.root_body, mj_spec.modelname)


# --------------------------------------------------------------------------------- MJCF
_Getter = Callable[[mujoco.MjModel, int], np.ndarray]


def _dof(field: str) -> _Getter:
    return lambda m, j: getattr(m, field)[m.jnt_dofadr[j] : m.jnt_dofadr[j] + 1]


# Where the compiled value of each numeric attribute is, by element: object type and getters.
_FIELDS: dict[str, tuple[mujoco.mjtObj, dict[str, _Getter]]] = {
    "body": (
        mujoco.mjtObj.mjOBJ_BODY,
        {
            "pos": lambda m, i: m.body_pos[i],
            "quat": lambda m, i: m.body_quat[i],
            "gravcomp": lambda m, i: m.body_gravcomp[i],
        },
    ),
    "joint": (
        mujoco.mjtObj.mjOBJ_JOINT,
        {
            "pos": lambda m, i: m.jnt_pos[i],
            "axis": lambda m, i: m.jnt_axis[i],
            "range": lambda m, i: m.jnt_range[i],
            "armature": _dof("dof_armature"),
            "damping": _dof("dof_damping"),
            "frictionloss": _dof("dof_frictionloss"),
        },
    ),
    "geom": (
        mujoco.mjtObj.mjOBJ_GEOM,
        {
            "size": lambda m, i: m.geom_size[i],
            "pos": lambda m, i: m.geom_pos[i],
            "quat": lambda m, i: m.geom_quat[i],
            "friction": lambda m, i: m.geom_friction[i],
            "solref": lambda m, i: m.geom_solref[i],
            "solimp": lambda m, i: m.geom_solimp[i],
        },
    ),
    "site": (
        mujoco.mjtObj.mjOBJ_SITE,
        {
            "size": lambda m, i: m.site_size[i],
            "pos": lambda m, i: m.site_pos[i],
            "quat": lambda m, i: m.site_quat[i],
        },
    ),
    "camera": (
        mujoco.mjtObj.mjOBJ_CAMERA,
        {
            "pos": lambda m, i: m.cam_pos[i],
            "quat": lambda m, i: m.cam_quat[i],
            "fovy": lambda m, i: m.cam_fovy[i],
        },
    ),
    "light": (
        mujoco.mjtObj.mjOBJ_LIGHT,
        {"pos": lambda m, i: m.light_pos[i], "dir": lambda m, i: m.light_dir[i]},
    ),
    "general": (
        mujoco.mjtObj.mjOBJ_ACTUATOR,
        {
            "gainprm": lambda m, i: m.actuator_gainprm[i],
            "biasprm": lambda m, i: m.actuator_biasprm[i],
            "ctrlrange": lambda m, i: m.actuator_ctrlrange[i],
            "forcerange": lambda m, i: m.actuator_forcerange[i],
            "gear": lambda m, i: m.actuator_gear[i],
        },
    ),
}
_EQUALITY_FIELDS: dict[str, _Getter] = {
    "polycoef": lambda m, i: m.eq_data[i, :5],
    "solref": lambda m, i: m.eq_solref[i],
    "solimp": lambda m, i: m.eq_solimp[i],
}


def _set_full_precision(
    e: ET.Element, getters: dict[str, _Getter], m: mujoco.MjModel, i: int
) -> None:
    """Rewrite the numeric attributes of ``e`` that MuJoCo's writer rounded, keeping their count."""
    for attr, get in getters.items():
        if attr in e.attrib:
            n = len(e.attrib[attr].split())
            e.attrib[attr] = _fmt(np.atleast_1d(np.asarray(get(m, i), dtype=float))[:n])


def mjcf_string(spec: HarvesterSpec = LOCOHARV3) -> str:
    """The standalone MJCF of the twin of ``spec`` (robot on its floor), as text: MuJoCo's
    writer, every number at the compiled model's full precision (module docstring)."""
    mj_spec = robot_spec(harvester=spec)
    model = mj_spec.compile()
    if model.nmesh:
        raise ValueError("the twin has meshes; writing them is not implemented")
    root = ET.fromstring(mj_spec.to_xml())
    equalities = _equalities(root)
    in_equality = {id(e) for e in equalities}
    for tag, (objtype, getters) in _FIELDS.items():
        for e in root.iter(tag):
            name = e.get("name")
            if name is None or id(e) in in_equality:
                continue
            i = mujoco.mj_name2id(model, objtype, name)
            if i < 0:
                raise ValueError(f"MJCF <{tag} name={name!r}> is not in the compiled model")
            _set_full_precision(e, getters, model, i)
            if tag == "geom" and "mass" in e.attrib:  # the spec's mass (not kept per geom)
                e.attrib["mass"] = _fmt(mj_spec.geom(name).mass)
    for i, e in enumerate(equalities):  # in model order; some have no name
        _set_full_precision(e, _EQUALITY_FIELDS, model, i)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def _equalities(root: ET.Element) -> list[ET.Element]:
    return [e for section in root.iter("equality") for e in section]


def export_mjcf(path: str | Path, spec: HarvesterSpec = LOCOHARV3) -> Path:
    """Write the twin of ``spec`` as standalone MJCF ``locoharv3.xml`` into the directory
    ``path`` (created if missing); returns the file's path."""
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    file = out / MJCF_FILENAME
    file.write_text(mjcf_string(spec))
    return file

"""TRAC-IK (``pytracik``) as an IK peer of ``solve_ik`` (``locoharv bench planning``).

TRAC-IK reads the twin's URDF, the file ``locoharv twin export --format urdf`` writes
(:func:`locoharv.robot.export.urdf_string`), and solves on its chain from the link
``dual_arm_mount`` (the mount frame M, the small arms' base frame) to the tool frame link
``left_ee`` or ``right_ee``: so this peer also checks that the export's arms are the analytic
chains. Each call runs TRAC-IK's two solvers side by side (KDL's Newton iteration with random
restarts and an NLopt SQP) from q0 and returns the first answer within its error ``eps`` of the
target frame, or a failure when its timeout (the per-target budget) runs out.

pytracik 0.0.3's ``ik`` takes a full target frame and no tolerance bounds, so both arms get the
full tool pose X_MT of the sampled configuration (module docstring of ``bench_peers``).

pytracik is the ``bench`` extra and is imported inside the functions that need it.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from importlib import import_module
from typing import Any

import numpy as np

from locoharv.errors import MissingExtraError
from locoharv.experiments.bench_peers import IkCase, IkRun
from locoharv.robot.kinematics import SerialChain
from locoharv.robot.transforms import quat_from_matrix

__all__ = ["BASE_LINK", "EPS", "TIP_LINKS", "TracIkArm", "twin_urdf"]

# The URDF link of the mount frame M and the tool frame link of each small arm
# (locoharv.robot.export: one link per twin body, the sites as frame links).
BASE_LINK = "dual_arm_mount"
TIP_LINKS = {"left_arm": "left_ee", "right_arm": "right_ee"}
# TRAC-IK's error bound per component of the frame error twist [m, rad]: 0.1 mm per axis as
# Drake's box, 0.1 mrad per rotation axis (no separate bound is exposed).
EPS = 1e-4


def _pytracik() -> Any:
    """pytracik, imported on demand.

    Raises:
        MissingExtraError: pytracik (the ``bench`` extra) is not installed.
    """
    try:
        return import_module("pytracik")
    except ImportError as exc:
        raise MissingExtraError("pytracik", "bench") from exc


def twin_urdf() -> str:
    """The twin's URDF for KDL: ``urdf_string()`` with the root link's inertial left out.

    KDL cannot give a root link an inertia and says so on stderr at every parse; the arms'
    chains start far below the root, so nothing the solver uses changes.
    """
    from locoharv.robot.export import urdf_string

    robot = ET.fromstring(urdf_string())
    root_links = {link.get("name") for link in robot.iter("link")} - {
        child.get("link") for child in robot.iter("child")
    }
    for link in robot.iter("link"):
        inertial = link.find("inertial")
        if link.get("name") in root_links and inertial is not None:
            link.remove(inertial)
    return ET.tostring(robot, encoding="unicode")


class TracIkArm:
    """TRAC-IK set up for one arm on the twin's URDF.

    Args:
        chain: the arm (its name picks the tip link).
        urdf: URDF text (:func:`twin_urdf`).
        budget_ms: per-target time budget [ms], TRAC-IK's timeout.

    Raises:
        MissingExtraError: pytracik (the ``bench`` extra) is not installed.
        ValueError: the URDF's chain has another number of joints than ``chain``.
    """

    def __init__(self, chain: SerialChain, urdf: str, budget_ms: float) -> None:
        tracik = _pytracik()
        self._tracik = tracik
        self.chain = chain
        self.solver = tracik.TRAC_IK(
            BASE_LINK, TIP_LINKS[chain.name], urdf, 1e-3 * budget_ms, EPS, tracik.SolveType.Speed
        )
        dof = tracik.get_num_joints(self.solver)
        if dof != chain.dof:
            raise ValueError(f"{chain.name}: the URDF chain has {dof} joints, not {chain.dof}")

    def fk(self, q: np.ndarray) -> np.ndarray:
        """KDL's tool pose X_MT [m] at ``q`` [rad], shape ``(4, 4)``."""
        return np.asarray(self._tracik.fk(self.solver, np.asarray(q, dtype=float)))

    def run(self, case: IkCase) -> IkRun:
        """TRAC-IK on every target of ``case``: its target frame from X_MT, then one ``ik``.

        Build + solve includes the rotation's conversion to TRAC-IK's quaternion; solve only
        is the ``ik`` call. q is TRAC-IK's answer, NaN where it reported failure.
        """
        if case.chain.name != self.chain.name:
            raise ValueError(f"case of {case.chain.name}, TRAC-IK set up for {self.chain.name}")
        ik = self._tracik.ik
        n = case.n
        total = np.empty(n)
        solve = np.empty(n)
        Q = np.full((n, self.chain.dof), np.nan)
        for k in range(n):
            t0 = time.perf_counter()
            X = case.poses[k]
            w, x, y, z = quat_from_matrix(X[:3, :3])
            p = X[:3, 3]
            q0 = np.ascontiguousarray(case.starts[k], dtype=float)
            t1 = time.perf_counter()
            out = ik(self.solver, q0, p[0], p[1], p[2], x, y, z, w)
            t2 = time.perf_counter()
            total[k], solve[k] = 1e3 * (t2 - t0), 1e3 * (t2 - t1)
            if out[0] >= 0:  # TRAC-IK's return code: >= 0 is a solution
                Q[k] = out[1:]
        return IkRun(total, solve, Q, np.ones(n, dtype=np.int64))

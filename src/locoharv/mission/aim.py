"""Aiming the wrist camera: Spot arm poses that look at a point, as an operator aims it.

The operator points the Spot arm's wrist camera at the tree before the framework starts (paper
sec. V): at the start to pick a fruit (APPROACH's look) and at the stand-off to frame the chosen
one (SURVEY). :func:`survey_poses` lists the candidate poses for a point in the body frame B,
best first; the mission takes the first one the planner can reach without collision.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.robot.spec import LOCOHARV3, HarvesterSpec

__all__ = [
    "AIM_TOLERANCE_RAD",
    "SURVEY_DISTANCE_M",
    "SURVEY_MAX_WRIST_RAD",
    "survey_pose",
    "survey_poses",
]

# The survey view: the camera about 0.5 m from the fruit (the D435i needs more than 0.28 m,
# REFERENCE.md; the fruit then fills a good part of the image) [m], and the wrist pitch kept
# clear of the forearm (it hits the wrist roll link beyond about 100°) [rad].
SURVEY_DISTANCE_M = 0.5
SURVEY_MAX_WRIST_RAD = math.radians(70.0)
# Rounds of the wrist-pitch correction (each leaves about a tenth of the error) [-].
AIM_ITERATIONS = 4
# A candidate whose view is still farther than this off the point is dropped (the hand right
# at the point, where the wrist's pitch barely turns the view) [rad].
AIM_TOLERANCE_RAD = math.radians(3.0)


def survey_poses(
    point_B: ArrayLike,
    distance_m: float = SURVEY_DISTANCE_M,
    spec: HarvesterSpec = LOCOHARV3,
) -> list[NDArray[np.float64]]:
    """Spot arm joints that point the wrist camera at ``point_B`` (in B, [m]), best first.

    The shoulder turns towards the point (its yaw joint), and over a grid of shoulder and elbow
    pitches (10° steps) the wrist pitches the hand's view onto it; a pose whose wrist pitch
    stays within :data:`SURVEY_MAX_WRIST_RAD` and whose view is within
    :data:`AIM_TOLERANCE_RAD` of the point is a candidate. Views from level or below come
    first: a fruit hangs under its shoot's leaves, so a camera looking up at it sees past them
    more often than one looking down through them; then the hand's distance to the point nearest
    ``distance_m``.
    """
    chain = spec.chain("spot_arm")
    target = np.asarray(point_B, dtype=float)
    shoulder = np.asarray(spec.spot_arm[0].offset, dtype=float)
    yaw = math.atan2(float(target[1] - shoulder[1]), float(target[0] - shoulder[0]))
    ranked: list[tuple[bool, float, int, NDArray[np.float64]]] = []
    for sh1 in np.radians(np.arange(-130.0, -50.0, 10.0)):
        for el0 in np.radians(np.arange(60.0, 160.0, 10.0)):
            q = np.array([yaw, sh1, el0, 0.0, -(sh1 + el0), 0.0])
            for _ in range(AIM_ITERATIONS):
                # Pitch the wrist by the angle between where the hand looks and the point (the
                # hand's origin moves with the wrist, hence a few rounds).
                X = chain.fk(q)
                delta = target - X[:3, 3]
                want = math.atan2(float(delta[2]), float(np.hypot(delta[0], delta[1])))
                x = X[:3, 0]
                have = math.atan2(float(x[2]), float(np.hypot(x[0], x[1])))
                q[4] -= want - have
            X = chain.fk(q)
            delta = target - X[:3, 3]
            off = float(X[:3, 0] @ delta) / max(float(np.linalg.norm(delta)), 1e-9)
            if abs(q[4]) > SURVEY_MAX_WRIST_RAD or off < math.cos(AIM_TOLERANCE_RAD):
                continue
            above = float(delta[2]) < 0.0  # the hand above the point, looking down
            score = abs(float(np.linalg.norm(delta)) - distance_m)
            ranked.append((above, score, len(ranked), q))
    ranked.sort(key=lambda item: item[:3])
    return [q for *_, q in ranked]


def survey_pose(
    point_B: ArrayLike,
    is_valid: Callable[[NDArray[np.float64]], bool] | None = None,
    distance_m: float = SURVEY_DISTANCE_M,
    spec: HarvesterSpec = LOCOHARV3,
) -> NDArray[np.float64]:
    """The best of :func:`survey_poses` that ``is_valid`` accepts (a callable on the joints,
    e.g. the collision checker; None: any).

    Raises:
        ValueError: no candidate (the point is out of the camera's reach) or none valid.
    """
    for q in survey_poses(point_B, distance_m, spec):
        if is_valid is None or is_valid(q):
            return q
    raise ValueError(
        f"no survey pose sees a point at {np.round(np.asarray(point_B, float), 2).tolist()} m in B"
    )

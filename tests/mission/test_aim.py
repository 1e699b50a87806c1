"""Aiming the wrist camera (mission/aim.py): every candidate looks at the point, level or
below first, the shoulder turned to it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from locoharv.mission.aim import SURVEY_DISTANCE_M, SURVEY_MAX_WRIST_RAD, survey_pose, survey_poses
from locoharv.robot.spec import LOCOHARV3


@pytest.mark.parametrize("point", [(1.1, 0.0, 0.7), (1.05, -0.26, 0.7), (1.2, 0.3, 0.55)])
def test_every_candidate_points_the_camera_at_the_point(point: tuple[float, ...]) -> None:
    chain = LOCOHARV3.chain("spot_arm")
    p = np.asarray(point)
    poses = survey_poses(p)
    assert len(poses) > 5
    below = []
    for q in poses:
        X = chain.fk(q)
        d = p - X[:3, 3]
        # The hand's x axis (the camera's view) is within a few degrees of the point.
        assert float(X[:3, 0] @ d / np.linalg.norm(d)) > math.cos(math.radians(3.0))
        assert abs(q[4]) <= SURVEY_MAX_WRIST_RAD
        below.append(bool(d[2] >= 0.0))
    # Views from level or below come first, then those from above.
    assert below == sorted(below, reverse=True) and below[0]
    best = chain.fk(poses[0])[:3, 3]
    assert abs(float(np.linalg.norm(p - best)) - SURVEY_DISTANCE_M) < 0.15


def test_a_validity_check_picks_the_first_valid_and_none_valid_raises() -> None:
    p = np.array([1.1, 0.0, 0.7])
    poses = survey_poses(p)
    second = survey_pose(p, lambda q: not np.array_equal(q, poses[0]))
    np.testing.assert_array_equal(second, poses[1])
    with pytest.raises(ValueError, match="no survey pose"):
        survey_pose(p, lambda q: False)

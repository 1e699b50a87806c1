"""The camera locator's post-processing of the pose pipeline's fruit: the peduncle up, the
plumb prior on the axis of a hanging fruit, and the nominal length for partial views."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from locoharv.mission.locator import NOMINAL_LENGTH_M, CameraLocator


def _intrinsics() -> SimpleNamespace:
    return SimpleNamespace(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0)


class _Robot:
    def camera_frame(self) -> SimpleNamespace:
        return SimpleNamespace(
            color_intrinsics=_intrinsics(),
            depth_intrinsics=_intrinsics(),
            X_color_depth=np.eye(4),
            X_W_color=np.eye(4),
            rgb=np.zeros((48, 64, 3), np.uint8),
            depth=np.zeros((48, 64), np.float32),
            time=3.0,
        )

    def time(self) -> float:
        return 3.0


class _Pipeline:
    """Stands in for ``FruitPerception``: returns the given fruit (axis, length) as found."""

    def __init__(self, fruits: list[tuple[np.ndarray, float]]) -> None:
        self.camera: Any = None
        self.fruits = [
            SimpleNamespace(
                position_corrected_W=np.array([1.0, 0.0, 1.2]),
                axis_corrected_W=axis,
                extents_m=np.array([0.06, 0.06, length]),
                confidence=0.9 - 0.1 * i,
            )
            for i, (axis, length) in enumerate(fruits)
        ]

    def __call__(self, rgb: Any, depth: Any, X_W_color: Any) -> SimpleNamespace:
        return SimpleNamespace(result=SimpleNamespace(fruits=self.fruits, message="ok"))


def _tilted(deg: float, sign: float = 1.0) -> np.ndarray:
    a = math.radians(deg)
    return sign * np.array([math.sin(a), 0.0, math.cos(a)])


def _locate(fruits: list[tuple[np.ndarray, float]], **kwargs: Any) -> list[Any]:
    locator = CameraLocator(detector=None, **kwargs)  # type: ignore[arg-type]
    locator._perception = _Pipeline(fruits)  # type: ignore[assignment]
    return locator.locate(_Robot())  # type: ignore[arg-type]


def test_a_fruit_hanging_near_plumb_gets_the_vertical_axis() -> None:
    # 10° off (a typical OBB error), pointing down: the vertical; 45° off: kept (it rests on
    # something); 80° off from a partial view (implausible 5 cm length): the vertical, with
    # the nominal length.
    estimates = _locate([(_tilted(10.0, -1.0), 0.1), (_tilted(45.0), 0.1), (_tilted(80.0), 0.05)])
    np.testing.assert_allclose(estimates[0].axis_W, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(estimates[1].axis_W, _tilted(45.0))
    np.testing.assert_allclose(estimates[2].axis_W, [0.0, 0.0, 1.0])
    assert estimates[2].length_m == pytest.approx(NOMINAL_LENGTH_M)
    assert [e.confidence for e in estimates] == sorted(
        (e.confidence for e in estimates), reverse=True
    )


def test_the_plumb_prior_can_be_switched_off() -> None:
    estimates = _locate([(_tilted(10.0, -1.0), 0.1)], plumb_tilt_max_deg=None)
    np.testing.assert_allclose(estimates[0].axis_W, _tilted(10.0))  # only turned peduncle-up
    estimates = _locate([(_tilted(10.0), 0.1)], plumb_tilt_max_deg=5.0)
    np.testing.assert_allclose(estimates[0].axis_W, _tilted(10.0))

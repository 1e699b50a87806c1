"""Benchmark of the pose pipeline alone (everything after the network) on synthetic frames.

``locoharv bench perception`` (:func:`locoharv.experiments.eval_perception.benchmark_perception`)
times detector and pipeline on frames rendered by the twin; :func:`benchmark_pipeline` times
:func:`~locoharv.perception.pose.estimate_fruit_poses` on its own, on an analytic frame
(:func:`~locoharv.perception.synthetic.render_synthetic_fruit`) with the true masks, so that the
number depends on neither the detector nor the renderer.
"""

from __future__ import annotations

import logging

import numpy as np

from locoharv.perception.camera_model import RgbdCameraModel, d435i_camera_model
from locoharv.perception.pose import estimate_fruit_poses
from locoharv.perception.synthetic import SyntheticFruit, render_synthetic_fruit

__all__ = ["benchmark_pipeline"]

logger = logging.getLogger(__name__)


def benchmark_pipeline(
    n: int = 100, camera: RgbdCameraModel | None = None, n_fruit: int = 3
) -> dict[str, float]:
    """Time everything after the network on a synthetic 640 × 480 RGB-D frame.

    The frame holds ``n_fruit`` noisy spheroid fruit 0.4–0.6 m away in front of a background at
    2 m (:func:`render_synthetic_fruit`); the masks are the true ones.

    Args:
        n: timed repetitions (after one warm-up).
        camera: the camera (default :func:`d435i_camera_model`).
        n_fruit: fruit in the frame (1–3).

    Returns:
        ``pipeline_ms`` (median), ``pipeline_p90_ms``, and the medians of ``align_ms``,
        ``clouds_ms`` and ``poses_ms`` [ms].
    """
    camera = camera or d435i_camera_model()
    layout = [
        SyntheticFruit((0.0, 0.02, 0.45), (0.1, -1.0, 0.2)),
        SyntheticFruit((-0.12, 0.0, 0.55), (0.0, -1.0, 0.0), 0.032, 0.048),
        SyntheticFruit((0.12, -0.03, 0.6), (0.3, -1.0, -0.1), 0.038, 0.055),
    ]
    rng = np.random.default_rng(0)
    rgb, depth, masks = render_synthetic_fruit(camera, layout[: max(1, min(n_fruit, 3))], 2.0, rng)
    scores = np.full(masks.shape[0], 0.9)
    estimate_fruit_poses(rgb, depth, masks, scores, camera)
    runs: dict[str, list[float]] = {
        "pipeline_ms": [],
        "align_ms": [],
        "clouds_ms": [],
        "poses_ms": [],
    }
    for _ in range(n):
        t = estimate_fruit_poses(rgb, depth, masks, scores, camera).timings_ms
        for key, values in runs.items():
            values.append(t[key])
    out = {key: float(np.median(v)) for key, v in runs.items()}
    out["pipeline_p90_ms"] = float(np.percentile(runs["pipeline_ms"], 90))
    logger.info("pose pipeline: median %.2f ms over %d frames", out["pipeline_ms"], n)
    return out

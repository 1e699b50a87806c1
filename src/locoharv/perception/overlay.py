"""Overlays for people: masks, boxes, scores and pose axes drawn on the colour image."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw

from locoharv.perception.detector import Detections
from locoharv.perception.pose import PerceptionResult
from locoharv.robot.sensors import PinholeIntrinsics

__all__ = ["draw_overlay"]

_PALETTE = ((230, 90, 60), (70, 160, 240), (250, 200, 40), (150, 230, 90), (220, 100, 230))
_AXIS_LENGTH_M = 0.05


def _project(K: PinholeIntrinsics, p: NDArray[np.floating]) -> tuple[float, float] | None:
    if p[2] <= 1e-6:
        return None
    return (K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy)


def draw_overlay(
    rgb: NDArray[np.uint8],
    detections: Detections,
    result: PerceptionResult,
    color_K: PinholeIntrinsics,
    alpha: float = 0.45,
) -> Image.Image:
    """Masks tinted over the image, boxes with scores, and each fruit's estimated centre with
    its pose axes (x red, y green, z = long axis blue)."""
    base = rgb.astype(np.float32)
    for k in range(len(detections)):
        tint = np.array(_PALETTE[k % len(_PALETTE)], dtype=np.float32)
        m = detections.masks[k]
        base[m] = (1 - alpha) * base[m] + alpha * tint
    img = Image.fromarray(base.clip(0, 255).astype(np.uint8))
    draw = ImageDraw.Draw(img)
    for k in range(len(detections)):
        colour = _PALETTE[k % len(_PALETTE)]
        x1, y1, x2, y2 = (float(v) for v in detections.boxes[k])
        draw.rectangle([x1, y1, x2, y2], outline=colour, width=2)
        draw.text((x1 + 3, max(0.0, y1 - 12)), f"avocado {detections.scores[k]:.2f}", fill=colour)
    for fruit in result.fruits:
        c = np.asarray(fruit.position_corrected_color, dtype=float)
        origin = _project(color_K, c)
        if origin is None:
            continue
        axes_rgb = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
        for axis, axis_rgb in zip(fruit.R_color_fruit.T, axes_rgb):
            tip = _project(color_K, c + _AXIS_LENGTH_M * axis)
            if tip is not None:
                draw.line([origin, tip], fill=axis_rgb, width=3)
        r = 4
        draw.ellipse(
            [origin[0] - r, origin[1] - r, origin[0] + r, origin[1] + r],
            outline=(255, 255, 255),
            width=2,
        )
        draw.text(
            (origin[0] + 6, origin[1] + 4), f"{np.linalg.norm(c):.2f} m", fill=(255, 255, 255)
        )
    if not result.fruits and result.message:
        draw.text((8, 8), result.message, fill=(255, 255, 255))
    return img

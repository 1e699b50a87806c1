"""Perception: RGB-D frames and camera parameters in, fruit detections and poses out.

Works on frames alone (saved from the twin or live from a RealSense); imports neither the
simulator nor the planners.
"""

from locoharv.perception.alignment import align_depth_to_color
from locoharv.perception.camera_model import (
    RgbdCameraModel,
    d435i_camera_model,
    load_camera_json,
    save_camera_json,
)
from locoharv.perception.pointcloud import (
    backproject,
    kmeans,
    mask_point_cloud,
    range_histogram_filter,
)
from locoharv.perception.pose import FruitPose, PerceptionResult, PoseConfig, estimate_fruit_poses
from locoharv.perception.shape_fit import OrientedBox, fit_axisymmetric, oriented_bounding_box
from locoharv.perception.synthetic import SyntheticFruit, render_synthetic_fruit

__all__ = [
    "FruitPose",
    "OrientedBox",
    "PerceptionResult",
    "PoseConfig",
    "RgbdCameraModel",
    "SyntheticFruit",
    "align_depth_to_color",
    "backproject",
    "d435i_camera_model",
    "estimate_fruit_poses",
    "fit_axisymmetric",
    "kmeans",
    "load_camera_json",
    "mask_point_cloud",
    "oriented_bounding_box",
    "range_histogram_filter",
    "render_synthetic_fruit",
    "save_camera_json",
]

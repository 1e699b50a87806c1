"""The RealSense driver: twin frames recorded through rs.software_device and played back
through the driver's own pipeline come out as the twin gave them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from locoharv.drivers.realsense import (
    BAG_DEPTH_UNITS_M,
    RealSenseCamera,
    RealSenseConfig,
    write_bag,
)
from locoharv.perception.alignment import align_depth_to_color
from locoharv.sim.backend import SimRobot
from locoharv.sim.scene import load_scene
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import build_world


@pytest.fixture(scope="module")
def twin_frames() -> list:
    sim = Simulator(build_world(load_scene("lab"), 0))
    robot = SimRobot(sim, np.random.default_rng(0))
    frames = []
    for _ in range(2):
        frames.append(robot.camera_frame())
        sim.step(0.1)
    robot.close()
    return frames


def test_recorded_twin_frames_play_back_through_the_driver(
    twin_frames: list, tmp_path: Path
) -> None:
    path = tmp_path / "twin.db3"
    assert write_bag(twin_frames, path) == 2
    with RealSenseCamera(RealSenseConfig(recording=str(path))) as camera:
        # Intrinsics and extrinsics are the recording's, read back from the device.
        ref = twin_frames[0]
        for got, want in ((camera.color_intrinsics, ref.color_intrinsics),
                          (camera.depth_intrinsics, ref.depth_intrinsics)):  # fmt: skip
            assert got is not None
            assert (got.width, got.height) == (want.width, want.height)
            np.testing.assert_allclose([got.fx, got.fy, got.cx, got.cy],
                                       [want.fx, want.fy, want.cx, want.cy], rtol=1e-6)  # fmt: skip
        np.testing.assert_allclose(camera.X_color_depth, ref.X_color_depth, atol=1e-6)
        for want in twin_frames:
            frame = camera.frame(want.X_W_color)
            np.testing.assert_array_equal(frame.rgb, want.rgb)
            assert frame.depth.dtype == np.float32
            np.testing.assert_allclose(frame.depth, want.depth, atol=BAG_DEPTH_UNITS_M / 2 + 1e-6)
            np.testing.assert_array_equal(frame.depth == 0, want.depth == 0)
            np.testing.assert_allclose(frame.X_W_depth, want.X_W_depth, atol=1e-6)
            # Same alignment as the twin's frames: depth re-projected into the colour image.
            a = align_depth_to_color(frame.depth, frame.depth_intrinsics, frame.color_intrinsics,
                                     frame.X_color_depth, frame.rgb.shape)  # fmt: skip
            b = align_depth_to_color(want.depth, want.depth_intrinsics, want.color_intrinsics,
                                     want.X_color_depth, want.rgb.shape)  # fmt: skip
            valid = (a > 0) & (b > 0)
            assert valid.mean() > 0.5
            err = np.abs(a[valid] - b[valid])
            # 1 mm storage steps only move the re-projection at depth edges.
            assert float(np.median(err)) < 1e-3 and float(np.mean(err < 2e-3)) > 0.99


def test_a_missing_recording_is_named(tmp_path: Path) -> None:
    from locoharv.errors import LocoHarvError

    with pytest.raises(LocoHarvError, match=r"recording: .*missing\.db3 not found"):
        RealSenseCamera(RealSenseConfig(recording=str(tmp_path / "missing.db3"))).start()

"""Run the shipped detector and the paper's RGB-D pose pipeline on a saved frame.

    python examples/perceive_frame.py [DIR]

DIR holds ``rgb.png``, ``depth.npy`` and ``camera.json`` (what ``locoharv twin render`` writes,
or the same layout filled from a real RealSense). Without DIR, the twin renders one first.
"""

import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from locoharv.perception.camera_model import load_camera_json
from locoharv.perception.detector import DEFAULT_MODEL, OnnxSegmenter
from locoharv.perception.pipeline import FruitPerception

if len(sys.argv) > 1:
    frame_dir = Path(sys.argv[1])
else:  # render a wrist-camera frame of the orchard twin
    from locoharv.sim.scene import load_scene
    from locoharv.sim.simulator import Simulator
    from locoharv.sim.snapshot import take_snapshot, write_snapshot
    from locoharv.sim.world import build_world

    frame_dir = Path(tempfile.mkdtemp(prefix="locoharv-frame-"))
    sim = Simulator(build_world(load_scene("orchard"), 3))
    write_snapshot(take_snapshot(sim, np.random.default_rng(0)), frame_dir)

rgb = np.asarray(Image.open(frame_dir / "rgb.png").convert("RGB"))
depth = np.load(frame_dir / "depth.npy")
perceive = FruitPerception(
    OnnxSegmenter(DEFAULT_MODEL), load_camera_json(frame_dir / "camera.json")
)
out = perceive(rgb, depth)
print(f"{len(out.detections)} detection(s) in {out.detector_ms:.0f} ms; {out.result.message}")
for fruit in out.result.fruits:
    c = np.round(fruit.position_corrected_color, 3).tolist()
    print(f"fruit at {c} m in the colour frame, confidence {fruit.confidence:.2f}")

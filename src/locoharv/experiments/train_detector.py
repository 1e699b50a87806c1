"""Train the fruit detector (YOLOv8n-seg, from scratch) on twin data and export it to ONNX.

This is the only module that touches ultralytics and torch, both in the optional ``train`` extra
(``pip install 'locoharv[train]'``; ultralytics is AGPL-3.0, see ``perception/models/LICENSE.md``).
They are imported inside :func:`train_detector`, so importing this module costs nothing and a
missing extra raises :class:`~locoharv.errors.MissingExtraError` naming it.

The shipped model (``perception/models/fruit_yolov8n_seg.onnx``) was made by::

    from locoharv.experiments.dataset import generate_dataset
    from locoharv.experiments.train_detector import train_detector

    generate_dataset(images=500, seed=0, out="data/train500")
    generate_dataset(images=200, seed=1, out="data/heldout200")  # seeds never used in training
    train_detector("data/train500/dataset.yaml", epochs=40, imgsz=320, out="runs/detector",
                   heldout_yaml="data/heldout200/dataset.yaml")

and, as a second stage, continued from that run's checkpoint on more data (a third seed)::

    generate_dataset(images=700, seed=2, out="data/train700s2")
    train_detector(["data/train500/dataset.yaml", "data/train700s2/dataset.yaml"], epochs=10,
                   out="runs/detector_stage2", heldout_yaml="data/heldout200/dataset.yaml",
                   init_weights="runs/detector/train/weights/last.pt")

(every argument of both stages is recorded in the shipped ``train_config.yaml``).

It runs fully offline: no pretrained weights (the network is built from ``yolov8n-seg.yaml``),
``YOLO_OFFLINE=1``, and ``YOLO_CONFIG_DIR`` pointing at a folder that holds the ``Arial.ttf``
ultralytics wants for its plots (any TTF; matplotlib's DejaVu Sans is copied there).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from locoharv.errors import MissingExtraError

__all__ = [
    "TrainConfig",
    "TrainResult",
    "evaluate_onnx",
    "export_onnx",
    "merge_datasets",
    "train_detector",
    "ultralytics_from_onnx",
]

logger = logging.getLogger(__name__)

MODEL_FILE = "fruit_yolov8n_seg.onnx"


@dataclass(frozen=True)
class TrainConfig:
    """Training settings passed to ultralytics (the rest are its defaults).

    Attributes:
        model: network definition; ``yolov8n-seg.yaml`` builds YOLOv8n-seg with random weights.
        batch: images per batch.
        workers: data-loader processes.
        seed: training seed.
        threads: torch intra-op threads (the machine's cores) [-].
        close_mosaic: last epochs trained without mosaic augmentation.
        patience: epochs without improvement before stopping early.
        export_hw: input (height, width) of the exported ONNX model [px]; 256 × 320 holds a
            640 × 480 frame scaled by 1/2 (the training scale at ``imgsz=320``) with 8 px
            letterbox bands.
        opset: ONNX opset of the export.
    """

    model: str = "yolov8n-seg.yaml"
    batch: int = 16
    workers: int = 2
    seed: int = 0
    threads: int = 2
    close_mosaic: int = 5
    patience: int = 100
    export_hw: tuple[int, int] = (256, 320)
    opset: int = 12


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train_detector` produced.

    Attributes:
        weights: best PyTorch checkpoint.
        onnx: the exported ONNX model.
        metrics: validation metrics (``mask_map50``, ``mask_map50_95``, ``box_map50``,
            ``precision``, ``recall``, per validation set).
        seconds: wall time of training and export [s].
    """

    weights: Path
    onnx: Path
    metrics: dict[str, Any]
    seconds: float


def _offline_config_dir(out: Path) -> Path:
    """A YOLO_CONFIG_DIR with the font ultralytics would otherwise download."""
    import matplotlib

    config_dir = out / "ultralytics_config"
    font = config_dir / "Ultralytics" / "Arial.ttf"
    if not font.exists():
        font.parent.mkdir(parents=True, exist_ok=True)
        source = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
        shutil.copyfile(source, font)
    return config_dir


def _import_ultralytics(out: Path) -> Any:
    # ultralytics reads these when it is first imported: set them here, at command time.
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ.setdefault("YOLO_CONFIG_DIR", str(_offline_config_dir(out)))
    try:
        import ultralytics
    except ImportError as exc:
        raise MissingExtraError("ultralytics", "train") from exc
    return ultralytics


def _seg_metrics(metrics: Any) -> dict[str, float]:
    """The numbers we report from an ultralytics ``SegmentMetrics``."""
    return {
        "mask_map50": float(metrics.seg.map50),
        "mask_map50_95": float(metrics.seg.map),
        "box_map50": float(metrics.box.map50),
        "precision": float(metrics.seg.mp),
        "recall": float(metrics.seg.mr),
    }


def export_onnx(
    weights: str | Path, out: str | Path, export_hw: tuple[int, int] = (256, 320), opset: int = 12
) -> Path:
    """Export a YOLOv8-seg checkpoint to a static-shape ONNX model.

    Args:
        weights: ultralytics ``.pt`` checkpoint.
        out: destination ``.onnx`` path.
        export_hw: input (height, width) [px].
        opset: ONNX opset.

    Returns:
        ``out``.

    Raises:
        MissingExtraError: the ``train`` extra is not installed.
    """
    out = Path(out)
    ultralytics = _import_ultralytics(out.parent)
    model = ultralytics.YOLO(str(weights))
    exported = model.export(
        format="onnx",
        imgsz=list(export_hw),
        opset=opset,
        dynamic=False,
        simplify=False,
        half=False,
        device="cpu",
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(exported, out)
    return out


def merge_datasets(data_yamls: Sequence[str | Path], out: str | Path) -> Path:
    """One ultralytics data file training on the train splits of several generated datasets
    and validating on their val splits (ultralytics takes lists of image folders).

    Args:
        data_yamls: ``dataset.yaml`` files from
            :func:`locoharv.experiments.dataset.generate_dataset`, one class (avocado) each.
        out: the merged ``dataset.yaml`` to write.

    Returns:
        ``out``.
    """
    train: list[str] = []
    val: list[str] = []
    names: Any = None
    for data_yaml in data_yamls:
        path = Path(data_yaml).resolve()
        data = yaml.safe_load(path.read_text())
        root = Path(data.get("path", path.parent))
        train.append(str(root / data["train"]))
        val.append(str(root / data["val"]))
        names = names or data["names"]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    merged = {
        "train": train,
        "val": val,
        "names": names,
        "merged_from": [str(p) for p in data_yamls],
    }
    out.write_text(yaml.safe_dump(merged, sort_keys=False))
    return out


# Architectures tried, in order, when rebuilding a torch network from an ONNX export.
_SEG_YAMLS = tuple(f"yolov8{scale}-seg.yaml" for scale in "nsmlx")


def ultralytics_from_onnx(onnx_path: str | Path, tolerance: float = 1e-3) -> Any:
    """ultralytics' own torch model with exactly the weights of a YOLOv8-seg ONNX export.

    The export holds the fused network (every convolution with its batch norm folded in) under
    ultralytics' parameter names. The architecture is rebuilt from ultralytics' YAML (n, s, m, l
    or x: the first whose fused parameters have the export's names and shapes), fused, and
    loaded with the ONNX initializers; both are then run on one random input and must agree
    (``tolerance`` relative to the largest output), so a comparison of the two runtimes is a
    comparison of the same model. Used by ``locoharv bench perception``; needs no ``.pt`` file.

    Call it before MuJoCo renders anything in the process: torchvision's import loads triton,
    whose bundled LLVM crashes (segmentation fault) once Mesa's llvmpipe is loaded for EGL.

    Args:
        onnx_path: a YOLOv8-seg ONNX export (e.g. the shipped model).
        tolerance: largest allowed |torch − onnxruntime| over max |onnxruntime| [-].

    Returns:
        An ``ultralytics.YOLO`` wrapping the rebuilt network (``.predict`` runs it).

    Raises:
        MissingExtraError: ultralytics, torch or onnx (the ``train`` extra) is missing.
        DetectorModelError: no architecture matches, or the outputs disagree.
    """
    import ast
    import tempfile

    from locoharv.perception.detector import DetectorModelError

    ultralytics = _import_ultralytics(Path(tempfile.gettempdir()) / "locoharv-ultralytics")
    try:
        import onnx
        import torch
        import torchvision  # noqa: F401  (its import loads triton, see below)
        from onnx import numpy_helper
    except ImportError as exc:
        raise MissingExtraError(getattr(exc, "name", None) or "onnx", "train") from exc
    from ultralytics.nn.tasks import SegmentationModel

    proto = onnx.load(str(onnx_path))
    weights = {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}
    meta = {p.key: p.value for p in proto.metadata_props}
    names = ast.literal_eval(meta.get("names", "{0: 'class0'}"))
    net = None
    for yaml_name in _SEG_YAMLS:
        candidate = SegmentationModel(yaml_name, nc=len(names), verbose=False)
        candidate.fuse(verbose=False)
        state = candidate.state_dict()
        if set(state) == set(weights) and all(
            tuple(state[k].shape) == weights[k].shape for k in weights
        ):
            candidate.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in weights.items()})
            net = candidate
            break
    if net is None:
        raise DetectorModelError(
            f"{onnx_path}: its weights match none of {', '.join(_SEG_YAMLS)} (fused)"
        )
    net.names = names
    net.eval()

    import onnxruntime as ort

    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    inp = session.get_inputs()[0]
    h, w = (int(d) if isinstance(d, int) else 640 for d in inp.shape[2:])
    x = np.random.default_rng(0).random((1, 3, h, w), dtype=np.float32)
    expected = session.run(None, {inp.name: x})
    with torch.no_grad():
        got = net(torch.from_numpy(x))[0]  # (predictions, prototypes)
    for a, b in zip(expected, got):
        err = float(np.abs(a - b.numpy()).max())
        if err > tolerance * max(float(np.abs(a).max()), 1.0):
            raise DetectorModelError(
                f"{onnx_path}: the rebuilt torch network differs from the export by {err:.3g}"
            )
    model = ultralytics.YOLO(_SEG_YAMLS[0], task="segment")
    model.model = net
    return model


def train_detector(
    data_yaml: str | Path | Sequence[str | Path],
    epochs: int = 40,
    imgsz: int = 320,
    out: str | Path = "runs/detector",
    heldout_yaml: str | Path | None = None,
    config: TrainConfig | None = None,
    init_weights: str | Path | None = None,
) -> TrainResult:
    """Train YOLOv8n-seg on generated data, validate it, export it to ONNX.

    From scratch by default; with ``init_weights`` the network starts from one of our own
    earlier checkpoints (a second training stage, e.g. on more data) instead of random weights.
    No downloaded weights are ever used.

    Writes into ``out``: the ultralytics run (``train/``, with ``weights/best.pt`` and
    ``args.yaml``), the ONNX model, ``train_config.yaml`` (every training argument) and
    ``metrics.json`` (the dataset's val split, and ``heldout`` if given).

    Args:
        data_yaml: ``dataset.yaml`` from :func:`locoharv.experiments.dataset.generate_dataset`,
            or several, merged by :func:`merge_datasets` into ``out/dataset.yaml``.
        epochs: training epochs.
        imgsz: training image size (square mosaic side) [px]; run the model at the same scale.
        out: output directory.
        heldout_yaml: a second dataset from seeds never used in training, validated at the end.
        config: further settings.
        init_weights: an ultralytics ``.pt`` checkpoint of this network to start from (passed
            as ultralytics' ``pretrained``); None trains from scratch.

    Returns:
        Paths of the checkpoint and the ONNX model, and the metrics.

    Raises:
        MissingExtraError: the ``train`` extra (ultralytics, torch) is not installed.
    """
    cfg = config or TrainConfig()
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if isinstance(data_yaml, (str, Path)):
        data = Path(data_yaml).resolve()
    elif len(data_yaml) == 1:
        data = Path(data_yaml[0]).resolve()
    else:
        data = merge_datasets(data_yaml, out / "dataset.yaml").resolve()
    if init_weights is not None and not Path(init_weights).is_file():
        raise FileNotFoundError(f"no checkpoint at {init_weights} (--init-weights)")
    ultralytics = _import_ultralytics(out)
    import torch

    torch.set_num_threads(cfg.threads)
    model = ultralytics.YOLO(cfg.model)
    train_args: dict[str, Any] = {
        "data": str(data),
        "epochs": epochs,
        "imgsz": imgsz,
        "batch": cfg.batch,
        "workers": cfg.workers,
        "device": "cpu",
        "amp": False,
        # False: random initialisation; a path: start from that checkpoint's weights.
        "pretrained": str(Path(init_weights).resolve()) if init_weights is not None else False,
        "seed": cfg.seed,
        "deterministic": True,
        "close_mosaic": cfg.close_mosaic,
        "patience": cfg.patience,
        "project": str(out),
        "name": "train",
        "exist_ok": True,
        "plots": False,
        "verbose": False,
    }
    logger.info(
        "training %s for %d epochs at %d px on %s from %s",
        cfg.model,
        epochs,
        imgsz,
        data,
        init_weights or "scratch",
    )
    model.train(**train_args)
    run_dir = out / "train"
    weights = run_dir / "weights" / "best.pt"
    best = ultralytics.YOLO(str(weights))
    metrics: dict[str, Any] = {"imgsz": imgsz, "epochs": epochs}
    val_args = {"imgsz": imgsz, "batch": cfg.batch, "device": "cpu", "plots": False}
    metrics["val"] = _seg_metrics(best.val(data=train_args["data"], **val_args))
    if heldout_yaml is not None:
        heldout = str(Path(heldout_yaml).resolve())
        metrics["heldout"] = {"data": heldout, **_seg_metrics(best.val(data=heldout, **val_args))}
    onnx_path = export_onnx(weights, out / MODEL_FILE, cfg.export_hw, cfg.opset)
    seconds = time.perf_counter() - t0
    metrics["seconds"] = seconds
    config_record = {
        "train": train_args,
        # Every argument ultralytics used, defaults included (its own record of the run).
        "ultralytics_args": yaml.safe_load((run_dir / "args.yaml").read_text()),
        "locoharv": {**asdict(cfg), "export_hw": list(cfg.export_hw)},
        "versions": {"ultralytics": str(ultralytics.__version__), "torch": str(torch.__version__)},
    }
    (out / "train_config.yaml").write_text(yaml.safe_dump(config_record, sort_keys=False))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    logger.info("trained in %.0f s; metrics: %s", seconds, metrics)
    return TrainResult(weights, onnx_path, metrics, seconds)


def _average_precision(recall: NDArray[np.float64], precision: NDArray[np.float64]) -> float:
    """Area under the precision envelope, 101-point interpolated, as ultralytics computes it.

    Sentinels (recall 0, precision 1) and (1, 0) are added, the precision is made monotone
    (its envelope), sampled at 101 recall points and integrated with the trapezoidal rule; so
    a perfect detector scores 0.995, as in ultralytics' reports.
    """
    r = np.concatenate([[0.0], recall, [1.0]])
    p = np.concatenate([[1.0], precision, [0.0]])
    p = np.flip(np.maximum.accumulate(np.flip(p)))
    x = np.linspace(0.0, 1.0, 101)
    y = np.interp(x, r, p)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))  # trapezoidal rule


def evaluate_onnx(
    dataset: str | Path,
    model: str | Path | None = None,
    splits: tuple[str, ...] = ("val",),
    distance_m: tuple[float, float] | None = None,
    conf: float = 0.25,
    min_pixels: int = 30,
) -> dict[str, Any]:
    """Mask AP50 and recall of an ONNX model on a generated dataset, with NumPy only.

    Ground truth is the renderer's instance masks (``masks/``), not the label polygons. Each
    detection, best score first, matches the unmatched true mask it overlaps most if the mask
    IoU is at least 0.5 (true positive), else it is a false positive. AP50 is the 101-point
    interpolated area under the precision-recall curve over all detections (confidence from
    0.001). Recall is the share of true fruit matched at ``conf``. Fruit with fewer than
    ``min_pixels`` visible pixels, or (with ``distance_m``) whose centre is outside that range
    from the camera, are ignored: detecting them counts neither way.

    Args:
        dataset: root written by :func:`locoharv.experiments.dataset.generate_dataset`.
        model: ONNX model; default the shipped one.
        splits: splits to evaluate.
        distance_m: (near, far) range of fruit that count [m]; None = all.
        conf: operating confidence of the reported precision and recall [-].
        min_pixels: smallest fruit that counts [px].

    Returns:
        ``mask_map50``, ``recall``, ``precision`` (at ``conf``), ``images``, ``fruit``.
    """
    from PIL import Image

    from locoharv.perception.detector import OnnxSegmenter

    root = Path(dataset)
    segmenter = OnnxSegmenter(model, conf=0.001, max_det=100)
    scores: list[float] = []
    hits: list[bool] = []
    n_true = 0
    n_images = 0
    for split in splits:
        for image in sorted((root / "images" / split).glob("*.png")):
            n_images += 1
            rgb = np.asarray(Image.open(image).convert("RGB"))
            seg = np.asarray(Image.open(root / "masks" / split / image.name))
            info = json.loads((root / "camera" / split / f"{image.stem}.json").read_text())
            dist = {m["instance"]: m["distance_m"] for m in info["instances"]}
            ids, counts = np.unique(seg[seg > 0], return_counts=True)
            truth, counted = [], []
            for inst, count in zip(ids.tolist(), counts.tolist()):
                truth.append(seg == inst)
                d = dist.get(inst)
                in_range = distance_m is None or (
                    d is not None and distance_m[0] <= d <= distance_m[1]
                )
                counted.append(count >= min_pixels and in_range)
            n_true += sum(counted)
            detections = segmenter(rgb)
            taken = [False] * len(truth)
            for score, mask in zip(detections.scores.tolist(), detections.masks):
                best, best_iou = -1, 0.5
                for j, t in enumerate(truth):
                    if taken[j]:
                        continue
                    union = np.count_nonzero(mask | t)
                    iou = np.count_nonzero(mask & t) / union if union else 0.0
                    if iou >= best_iou:
                        best, best_iou = j, iou
                if best >= 0:
                    taken[best] = True
                    if not counted[best]:
                        continue  # an ignored fruit: neither true nor false positive
                scores.append(score)
                hits.append(best >= 0)
    order = np.argsort(-np.asarray(scores), kind="stable")
    tp = np.cumsum(np.asarray(hits, dtype=float)[order])
    fp = np.cumsum(1.0 - np.asarray(hits, dtype=float)[order])
    recall_curve = tp / max(n_true, 1)
    precision_curve = tp / np.maximum(tp + fp, 1e-12)
    at_conf = np.asarray(scores)[order] >= conf
    k = int(at_conf.sum())
    return {
        "mask_map50": _average_precision(recall_curve, precision_curve) if len(tp) else 0.0,
        "recall": float(recall_curve[k - 1]) if k else 0.0,
        "precision": float(precision_curve[k - 1]) if k else 0.0,
        "conf": conf,
        "images": n_images,
        "fruit": n_true,
        "distance_m": list(distance_m) if distance_m is not None else None,
    }

"""Instance-segmentation metrics: mask IoU, COCO-style mask AP, recall.

AP follows COCO's definition (Lin et al., "Microsoft COCO", ECCV 2014): detections of all images
are sorted by score; at each IoU threshold t a detection is a true positive if it matches a
not-yet-matched ground-truth mask with IoU ≥ t (greedy, best IoU); precision is made monotone
and integrated over 101 recall points. mAP50 is AP at t = 0.5; mAP50-95 averages t = 0.50, 0.55,
…, 0.95. One class here (avocado).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["FrameMatches", "mask_ap", "mask_iou", "match_frame"]

IOU_THRESHOLDS = np.round(np.arange(0.5, 0.951, 0.05), 2)
_RECALL_POINTS = np.linspace(0.0, 1.0, 101)


def mask_iou(pred: NDArray[np.bool_], truth: NDArray[np.bool_]) -> NDArray[np.float64]:
    """IoU of every predicted mask with every true mask: ``(k, H, W)`` × ``(m, H, W)`` →
    ``(k, m)``."""
    k, m = len(pred), len(truth)
    if k == 0 or m == 0:
        return np.zeros((k, m))
    P = pred.reshape(k, -1).astype(np.float32)
    T = truth.reshape(m, -1).astype(np.float32)
    inter = P @ T.T
    union = P.sum(1)[:, None] + T.sum(1)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0).astype(np.float64)


@dataclass(frozen=True)
class FrameMatches:
    """One frame's detections matched to its ground truth at every IoU threshold.

    Attributes:
        scores: detection scores ``(k,)``.
        true_positive: ``(len(IOU_THRESHOLDS), k)`` whether each detection matched counted
            truth.
        ranked: ``(len(IOU_THRESHOLDS), k)`` whether each detection enters the ranking at that
            threshold: False where it matched only ignored truth (neither true nor false
            positive).
        matched_truth: ``(k,)`` index of the true mask matched at IoU 0.5 (counted or ignored),
            or −1.
        n_truth: number of ground-truth instances that count (not ``ignore``).
    """

    scores: NDArray[np.float64]
    true_positive: NDArray[np.bool_]
    ranked: NDArray[np.bool_]
    matched_truth: NDArray[np.intp]
    n_truth: int


def match_frame(
    pred_masks: NDArray[np.bool_],
    scores: NDArray[np.floating],
    truth_masks: NDArray[np.bool_],
    ignore: NDArray[np.bool_] | None = None,
) -> FrameMatches:
    """Greedy COCO matching, highest score first, at every IoU threshold.

    As COCO's evaluator: a detection takes the not-yet-matched counted truth it overlaps most
    (IoU ≥ t); only if there is none may it take an ignored one (e.g. a tiny, cut, far or
    mostly hidden fruit), and then it is dropped from the ranking at that threshold: ignored
    truth neither counts as missed nor makes a detection of it a false positive.
    """
    score_values: NDArray[np.float64] = np.asarray(scores, dtype=np.float64)
    order = np.argsort(-score_values, kind="stable")
    ious = mask_iou(pred_masks[order], truth_masks)
    m = len(truth_masks)
    ignore = np.zeros(m, dtype=bool) if ignore is None else np.asarray(ignore, dtype=bool)
    k = len(order)
    n_thr = len(IOU_THRESHOLDS)
    tp = np.zeros((n_thr, k), dtype=bool)
    ranked = np.ones((n_thr, k), dtype=bool)
    matched = np.full(k, -1, dtype=np.intp)
    if m:
        for t, thr in enumerate(IOU_THRESHOLDS):
            taken = np.zeros(m, dtype=bool)
            for d in range(k):
                j = -1
                for pool in (~ignore, ignore):  # counted truth first, then ignored truth
                    cand = np.where(pool & ~taken, ious[d], -1.0)
                    best = int(np.argmax(cand))
                    if cand[best] >= thr:
                        j = best
                        break
                if j < 0:
                    continue  # a false positive at this threshold
                taken[j] = True
                if ignore[j]:
                    ranked[t, d] = False
                else:
                    tp[t, d] = True
                if t == 0:
                    matched[d] = j
    inv = np.argsort(order)
    return FrameMatches(
        score_values, tp[:, inv], ranked[:, inv], matched[inv], int((~ignore).sum())
    )


def mask_ap(frames: Sequence[FrameMatches]) -> dict[str, float]:
    """COCO mask AP over frames: ``map50``, ``map50_95`` and ``recall`` (at IoU 0.5, over all
    detections)."""
    n_truth = sum(f.n_truth for f in frames)
    if n_truth == 0:
        return {"map50": float("nan"), "map50_95": float("nan"), "recall": float("nan")}
    scores = np.concatenate([f.scores for f in frames])
    tps = np.concatenate([f.true_positive for f in frames], axis=1)
    ranked = np.concatenate([f.ranked for f in frames], axis=1)
    order = np.argsort(-scores, kind="stable")
    tps, ranked = tps[:, order], ranked[:, order]
    aps = []
    for t in range(len(IOU_THRESHOLDS)):
        hit = tps[t][ranked[t]]
        if hit.size == 0:
            aps.append(0.0)
            continue
        tp = np.cumsum(hit)
        fp = np.cumsum(~hit)
        recall = tp / n_truth
        precision = tp / np.maximum(tp + fp, 1)
        # Monotone precision envelope, sampled at 101 recall points.
        envelope = np.maximum.accumulate(precision[::-1])[::-1]
        idx = np.searchsorted(recall, _RECALL_POINTS, side="left")
        sampled = np.where(idx < len(envelope), envelope[np.minimum(idx, len(envelope) - 1)], 0.0)
        aps.append(float(np.mean(sampled)))
    final_recall = float(tps[0].sum() / n_truth)
    return {"map50": aps[0], "map50_95": float(np.mean(aps)), "recall": final_recall}

"""Mask IoU and COCO-style mask AP."""

from __future__ import annotations

import numpy as np
import pytest

from locoharv.perception.metrics import mask_ap, mask_iou, match_frame


def _disc(h: int, w: int, cx: float, cy: float, r: float) -> np.ndarray:
    y, x = np.mgrid[:h, :w]
    return (x - cx) ** 2 + (y - cy) ** 2 <= r**2


def test_mask_iou() -> None:
    a = np.zeros((1, 10, 10), bool)
    a[0, :5] = True
    b = np.zeros((2, 10, 10), bool)
    b[0, :5] = True
    b[1, :, :5] = True
    np.testing.assert_allclose(mask_iou(a, b), [[1.0, 25 / 75]])
    assert mask_iou(a[:0], b).shape == (0, 2)


def test_perfect_detections_have_ap_one() -> None:
    truth = np.stack([_disc(60, 80, 20, 30, 8), _disc(60, 80, 55, 30, 10)])
    frames = [match_frame(truth.copy(), np.array([0.9, 0.8]), truth) for _ in range(3)]
    ap = mask_ap(frames)
    assert ap["map50"] == pytest.approx(1.0)
    assert ap["map50_95"] == pytest.approx(1.0)
    assert ap["recall"] == pytest.approx(1.0)


def test_a_confident_false_positive_lowers_ap_and_a_miss_lowers_recall() -> None:
    truth = np.stack([_disc(60, 80, 20, 30, 8), _disc(60, 80, 55, 30, 10)])
    fp = _disc(60, 80, 70, 50, 5)
    pred = np.stack([fp, truth[0]])
    ap = mask_ap([match_frame(pred, np.array([0.95, 0.5]), truth)])
    assert ap["recall"] == pytest.approx(0.5)
    assert 0.0 < ap["map50"] < 0.5


def test_a_loose_mask_counts_at_50_not_at_95() -> None:
    truth = _disc(60, 80, 40, 30, 10)[None]
    loose = _disc(60, 80, 41, 30, 10)[None]  # shifted one pixel: IoU ≈ 0.88
    ap = mask_ap([match_frame(loose, np.array([0.9]), truth)])
    assert ap["map50"] == pytest.approx(1.0)
    assert ap["map50_95"] < 1.0


def test_ignored_truth_neither_misses_nor_false_positives() -> None:
    truth = np.stack([_disc(60, 80, 20, 30, 8), _disc(60, 80, 55, 30, 10)])
    ap = mask_ap([match_frame(truth[:1], np.array([0.9]), truth, ignore=np.array([False, True]))])
    assert ap["recall"] == pytest.approx(1.0)
    ap = mask_ap([match_frame(truth, np.array([0.9, 0.8]), truth, ignore=np.array([False, True]))])
    assert ap["map50"] == pytest.approx(1.0)


def test_detecting_ignored_truth_is_not_a_false_positive_at_any_threshold() -> None:
    """A detection of an ignored fruit is dropped from the ranking at every IoU threshold
    where it matches it, and still a false positive where it matches nothing."""
    truth = np.stack([_disc(60, 80, 20, 30, 8), _disc(60, 80, 55, 30, 10)])
    ignored_hit = _disc(60, 80, 56, 30, 10)  # IoU ≈ 0.9 with the ignored fruit
    pred = np.stack([ignored_hit, truth[0]])
    m = match_frame(pred, np.array([0.95, 0.5]), truth, ignore=np.array([False, True]))
    assert not m.ranked[0, 0] and m.ranked[-1, 0]  # ignored at IoU 0.5, unmatched at 0.95
    assert m.matched_truth.tolist() == [1, 0]
    ap = mask_ap([m])
    assert ap["map50"] == pytest.approx(1.0)
    assert ap["recall"] == pytest.approx(1.0)


def test_counted_truth_is_matched_before_ignored_truth() -> None:
    """As COCO: a detection overlapping a counted and an ignored fruit takes the counted one
    even when it overlaps the ignored one more."""
    truth = np.stack([_disc(60, 80, 30, 30, 10), _disc(60, 80, 36, 30, 10)])
    pred = _disc(60, 80, 34, 30, 10)[None]  # IoU 0.66 with the first, 0.8 with the second
    m = match_frame(pred, np.array([0.9]), truth, ignore=np.array([False, True]))
    assert m.matched_truth.tolist() == [0]
    assert mask_ap([m])["recall"] == pytest.approx(1.0)

"""The USAC wrappers: a pair on which OpenCV's USAC fails an internal assertion still gets a model."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stages.common.usac import find_essential, find_fundamental, find_homography
from stages.matches.verify import VerifyParams, epipolar_inliers, verify_pair

#: putative matches (SIFT + KLT) of two consecutive frames of a 200-frame static-orbit render (seed 0),
#: pixels; OpenCV 5.1's USAC_MAGSAC fundamental matrix raises on them for every seed
PAIR = Path(__file__).parent / "data" / "usac_assertion_pair.npz"


def _points() -> tuple[np.ndarray, np.ndarray]:
    d = np.load(PAIR)
    return d["p1"], d["p2"]


def test_fundamental_matrix_falls_back_to_ransac_where_usac_raises():
    p1, p2 = _points()
    try:
        cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, 1.5, 0.9999, 2000)
        raised = False
    except cv2.error:
        raised = True
    f, mask = find_fundamental(p1, p2, 1.5, 0.9999, 2000)
    assert f is not None and f.shape == (3, 3)
    assert mask.sum() >= 600  # 627 of 633 with RANSAC
    assert epipolar_inliers(f, p1, p2, 1.5).sum() >= 600
    # the premise, on the OpenCV this was found with; a fixed OpenCV simply never needs the fallback
    assert raised or cv2.__version__ != "5.1.0"


def test_verification_keeps_the_pair_instead_of_failing_the_clip():
    p1, p2 = _points()
    tv = verify_pair(p1, p2, VerifyParams())
    assert tv.F is not None and tv.n_inliers >= 600
    assert 0.0 <= tv.h_ratio <= 1.1


def test_homography_and_essential_wrappers_estimate_a_known_motion():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-2, -1.5, 4], [2, 1.5, 9], size=(300, 3))
    k = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    a = np.radians(4)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    x1 = pts @ k.T
    x1 = x1[:, :2] / x1[:, 2:]
    cam2 = pts @ rot.T + np.array([0.5, 0.0, 0.1])
    x2 = cam2 @ k.T
    x2 = x2[:, :2] / x2[:, 2:]
    e, mask = find_essential(x1, x2, k, 1.0)
    assert e is not None and mask.sum() >= 295
    n_front, r, t, _ = cv2.recoverPose(e[:3], x1, x2, k, mask=mask)
    assert n_front >= 295
    assert np.degrees(np.arccos(np.clip((np.trace(r @ rot.T) - 1) / 2, -1, 1))) < 0.5
    t_true = np.array([0.5, 0.0, 0.1]) / np.linalg.norm([0.5, 0.0, 0.1])
    assert np.degrees(np.arccos(np.clip(float(t.ravel() @ t_true), -1, 1))) < 1.0
    plane = np.c_[rng.uniform(-2, 2, (200, 2)), np.full(200, 5.0)]  # z = 5 plane: a homography explains it
    y1 = plane @ k.T
    y2 = (plane @ rot.T + np.array([0.5, 0.0, 0.1])) @ k.T
    h, hmask = find_homography(y1[:, :2] / y1[:, 2:], y2[:, :2] / y2[:, 2:], 1.0)
    assert h is not None and hmask.sum() == 200

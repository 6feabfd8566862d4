"""Metric functions and evaluate_scene on synthetic cameras and depth with hand-computed expectations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from annotate.evaluation import camera_metrics, depth_metrics, evaluate_scene, match_frames, pair_errors
from annotate.evaluation.metrics import focal_error_pct
from stages.common.layout import Scene


def _look_at(center: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 4) camera-from-world, OpenCV axes, looking from ``center`` at ``target`` (world z up)."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    return np.concatenate([r, (-r @ center)[:, None]], axis=1)


def _ring(n: int, radius: float = 5.0) -> np.ndarray:
    """(n, 3, 4) cameras on a wavy ring around the origin, all looking at it."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    centers = np.stack([radius * np.cos(a), radius * np.sin(a), 0.7 * np.sin(3 * a) + 1.0], axis=1)
    return np.stack([_look_at(c, np.zeros(3)) for c in centers])


def _rot(axis: np.ndarray, deg: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    th = math.radians(deg)
    return np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * k @ k


def _scene(cams: np.ndarray, depths: np.ndarray | None = None, **kw: object) -> Scene:
    n = len(cams)
    k = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    return Scene(
        image_names=[f"{i:04d}.png" for i in range(n)],
        cam_from_worlds=np.asarray(cams, dtype=np.float64),
        intrinsics=np.repeat(k[None], n, axis=0),
        depths=depths,
        sources=kw.pop("sources", [f"{i:04d}.jpg" for i in range(n)]),
        **kw,
    )


def _expected_auc(n_pairs: int, bad_errors: list[float], threshold: int) -> float:
    """AUC by hand from the histogram definition: good pairs (error 0) sit in bin 0, each bad pair in bin
    floor(e); the normalised cumulative histogram over bins 0..threshold-1 is averaged, x100."""
    cum = []
    for b in range(threshold):
        below = (n_pairs - len(bad_errors)) + sum(1 for e in bad_errors if math.floor(e) <= b)
        cum.append(below / n_pairs)
    return 100.0 * sum(cum) / threshold


def test_gt_against_itself_is_perfect() -> None:
    cams = _ring(9)
    depths = np.random.default_rng(0).uniform(1, 6, size=(9, 48, 64)).astype(np.float32)
    m = evaluate_scene(_scene(cams, depths), _scene(cams, depths), clip_id="self")
    for v in (m.auc3, m.auc5, m.auc30, m.rra5, m.rta5, m.delta125):
        assert v == pytest.approx(100.0, abs=1e-9)
    assert m.absrel == pytest.approx(0.0, abs=1e-9)
    assert m.registered_fraction == 1.0 and m.valid_fraction == 1.0


# 2.0 is nudged 1e-6° up: float rounding of an exact 2° could land it on either side of the 2° bin edge.
@pytest.mark.parametrize("deg", [2.0 + 1e-6, 2.5, 4.6, 7.3])
def test_rotation_error_on_one_frame(deg: float) -> None:
    n, k = 8, 3
    gt = _ring(n)
    pred = gt.copy()
    r_delta = _rot([0.3, -1.0, 0.4], deg)  # rotate camera k about its own centre
    pred[k] = r_delta @ gt[k]
    m = evaluate_scene(_scene(pred), _scene(gt))
    n_pairs = n * (n - 1) // 2  # 28
    bad = [deg] * (n - 1)  # the 7 pairs touching frame k: rotation error = deg, translation error <= deg
    assert m.auc3 == pytest.approx(_expected_auc(n_pairs, bad, 3), abs=1e-9)
    assert m.auc5 == pytest.approx(_expected_auc(n_pairs, bad, 5), abs=1e-9)
    assert m.auc30 == pytest.approx(_expected_auc(n_pairs, bad, 30), abs=1e-9)
    assert m.rra5 == pytest.approx(100.0 if deg < 5 else 100.0 * 21 / 28, abs=1e-9)
    if deg < 5:
        assert m.rta5 == pytest.approx(100.0, abs=1e-9)
    if deg == 2.5:  # the same numbers written out: 21 pairs in bin 0, 7 in bin 2
        assert m.auc3 == pytest.approx(100 * (0.75 + 0.75 + 1.0) / 3, abs=1e-9)  # 83.33
        assert m.auc5 == pytest.approx(100 * (0.75 * 2 + 3) / 5, abs=1e-9)  # 90.0


def test_global_similarity_of_the_world_leaves_cameras_perfect() -> None:
    gt = _ring(10)
    s, r_w, t_w = 3.7, _rot([1.0, 2.0, -0.5], 63.0), np.array([4.0, -2.0, 11.0])
    # world' = s R_w X + t_w  =>  cam_from_world' = [R R_w^T | s t - R R_w^T t_w]
    r = gt[:, :, :3] @ r_w.T
    pred = np.concatenate([r, (s * gt[:, :, 3] - r @ t_w)[:, :, None]], axis=2)
    m = evaluate_scene(_scene(pred), _scene(gt))
    for v in (m.auc3, m.auc5, m.auc30, m.rra5, m.rta5):
        assert v == pytest.approx(100.0, abs=1e-9)


def test_translation_sign_is_folded_like_vggt() -> None:
    gt = _ring(6)
    centers = -np.einsum("nji,nj->ni", gt[:, :, :3], gt[:, :, 3])
    mirrored = -centers  # point reflection: every relative translation flips sign, rotations unchanged
    pred = np.concatenate([gt[:, :, :3], -np.einsum("nij,nj->ni", gt[:, :, :3], mirrored)[:, :, None]], axis=2)
    r_err, t_err = pair_errors(gt, pred)
    assert np.abs(r_err).max() < 1e-4  # arccos near 1 resolves ~1e-6°
    assert np.abs(t_err).max() < 1e-4  # raw angle 180°, folded to min(e, 180 - e) = 0


def test_dropped_frame_counts_as_failure() -> None:
    n = 10
    gt = _ring(n)
    keep = [i for i in range(n) if i != 4]
    pred = _scene(gt[keep], sources=[f"{i:04d}.jpg" for i in keep])
    m = evaluate_scene(pred, _scene(gt))
    expected = 100.0 * 36 / 45  # 9 of the 45 pairs touch the dropped frame: error 180, in no bin
    for v in (m.auc3, m.auc5, m.auc30, m.rra5, m.rta5):
        assert v == pytest.approx(expected, abs=1e-9)
    assert m.registered_fraction == pytest.approx(0.9)
    missing = evaluate_scene(None, _scene(gt))
    assert missing.auc30 == 0.0 and missing.registered_fraction == 0.0 and missing.delta125 is None


def test_universe_restricts_the_frames_that_count() -> None:
    gt = _ring(8)
    keep = [0, 1, 2, 3, 4, 5]
    pred = _scene(gt[keep], sources=[f"{i:04d}.jpg" for i in keep])
    m = evaluate_scene(pred, _scene(gt), universe=[f"{i:04d}.png" for i in keep])
    assert m.auc30 == pytest.approx(100.0) and m.registered_fraction == 1.0
    m = evaluate_scene(pred, _scene(gt), universe=[0, 1, 2, 6])  # int keys: positions of file-name sources
    assert m.registered_fraction == pytest.approx(0.75)
    assert m.auc30 == pytest.approx(100.0 * 3 / 6)


def test_global_depth_scale_leaves_depth_perfect() -> None:
    gt = np.random.default_rng(1).uniform(0.5, 8.0, size=(4, 30, 40))
    d = depth_metrics(list(0.37 * gt), list(gt))
    assert d.delta125 == pytest.approx(100.0) and d.absrel == pytest.approx(0.0, abs=1e-12)
    assert d.scale == pytest.approx(1 / 0.37)


def test_planted_depth_error_gives_exact_delta_and_absrel() -> None:
    rng = np.random.default_rng(2)
    gt = rng.uniform(1.0, 5.0, size=(3, 40, 50))
    pred = gt.copy().ravel()
    order = np.argsort(gt.ravel())
    planted = order[-len(order) // 5 :: 2]  # every other pixel of the deepest 20%: exactly 10% of pixels
    assert len(planted) == gt.size // 10
    pred[planted] *= 1.3  # 30% too deep; all above the median, so the median (and the scale) is unchanged
    pred = 2.5 * pred.reshape(gt.shape)  # plus a global scale the alignment must undo
    d = depth_metrics(list(pred), list(gt))
    assert d.scale == pytest.approx(1 / 2.5)
    assert d.delta125 == pytest.approx(90.0, abs=1e-9)  # 1.3 >= 1.25 fails δ
    assert d.absrel == pytest.approx(0.1 * 0.3, abs=1e-12)


def test_depth_validity_masks_and_valid_fraction() -> None:
    gt = np.random.default_rng(3).uniform(1.0, 5.0, size=(2, 20, 40))
    pred = gt.copy()
    pred[:, :, :10] = 0.0  # a quarter of the pixels: no prediction
    masks = np.ones(gt.shape, dtype=bool)
    masks[:, :5, 10:] = False  # another 5 of 20 rows of the other 30 columns: masked out
    pred[:, :5, 10:] *= 3.0  # wrong, but masked, so it must not count
    gt_bad = gt.copy()
    gt_bad[:, -1, :] = np.nan  # GT invalid in the last row: excluded from accuracy only
    d = depth_metrics(list(pred), list(gt_bad), pred_masks=list(masks))
    assert d.valid_fraction == pytest.approx(1.0 - (10 * 20 + 5 * 30) / (20 * 40))
    assert d.delta125 == pytest.approx(100.0) and d.absrel == pytest.approx(0.0, abs=1e-12)
    assert d.n_pixels == 2 * (14 * 30)


def test_prediction_depth_is_resized_to_gt_resolution_nearest() -> None:
    cams = _ring(3)
    small = np.random.default_rng(4).uniform(1.0, 5.0, size=(3, 12, 16)).astype(np.float32)
    big = np.repeat(np.repeat(small, 2, axis=1), 2, axis=2)  # GT at 2x, constant on 2x2 blocks
    m = evaluate_scene(_scene(cams, 0.5 * small), _scene(cams, big))
    assert m.delta125 == pytest.approx(100.0) and m.absrel == pytest.approx(0.0, abs=1e-6)


def test_no_gt_depth_gives_null_depth_metrics() -> None:
    cams = _ring(4)
    m = evaluate_scene(_scene(cams, np.ones((4, 48, 64), np.float32)), _scene(cams))
    assert m.delta125 is None and m.absrel is None and m.valid_fraction is None
    assert m.auc30 == pytest.approx(100.0)


def test_frame_matching_rules() -> None:
    gt = _scene(_ring(5))  # sources 0000.jpg .. 0004.jpg
    by_stem = _scene(_ring(3), sources=["0004.png", "0001.png", "0009.png"])
    assert match_frames(by_stem, gt).tolist() == [-1, 1, -1, -1, 0]
    by_index = _scene(_ring(2), sources=[3, 0])  # int keys vs file-name GT: GT positions
    assert match_frames(by_index, gt).tolist() == [1, -1, -1, 0, -1]
    by_name = _scene(_ring(2), sources=None)
    by_name.image_names = ["0002.png", "0000.png"]
    assert match_frames(by_name, gt).tolist() == [1, -1, 0, -1, -1]
    by_position = _scene(_ring(5), sources=None)
    by_position.image_names = [f"x{i}.png" for i in range(5)]
    assert match_frames(by_position, gt).tolist() == [0, 1, 2, 3, 4]


def test_camera_metrics_need_two_frames() -> None:
    assert camera_metrics(_ring(1), _ring(1)) is None


def _k(f: float, w: int, h: int) -> np.ndarray:
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def test_focal_error_compares_focal_lengths_at_their_own_image_sizes():
    """A prediction at half the GT's resolution with half its focal length is exact; a focal length in the
    GT's pixels at half the size is 104 % long; 2 % long reads 2.0; fx and fy count half each; the median over frames ignores one bad frame of three."""
    gt = np.stack([_k(500.0, 640, 480)] * 3)
    assert focal_error_pct(gt, [(640, 480)] * 3, gt / 2 * [[1], [1], [2]], [(320, 240)] * 3) == pytest.approx(0.0)
    long = np.stack([_k(510.0, 320, 240)] * 3)  # pixels of another size: 510 / 320 against 500 / 640
    assert focal_error_pct(gt, [(640, 480)] * 3, long, [(320, 240)] * 3) == pytest.approx(104.0)
    pred = np.stack([_k(255.0, 320, 240)] * 3)
    assert focal_error_pct(gt, [(640, 480)] * 3, pred, [(320, 240)] * 3) == pytest.approx(2.0)
    fx_only = pred.copy()
    fx_only[:, 1, 1] = 250.0
    assert focal_error_pct(gt, [(640, 480)] * 3, fx_only, [(320, 240)] * 3) == pytest.approx(1.0)
    pred[2, 0, 0] = pred[2, 1, 1] = 400.0
    assert focal_error_pct(gt, [(640, 480)] * 3, pred, [(320, 240)] * 3) == pytest.approx(2.0)
    assert focal_error_pct(gt[:0], [], pred[:0], []) is None


def test_evaluate_scene_reports_the_focal_error_only_with_both_sizes():
    cams = _ring(4)
    gt = Scene([f"{i:05d}.png" for i in range(4)], cams, np.stack([_k(500.0, 640, 480)] * 4))
    gt.image_sizes = [(640, 480)] * 4
    pred = Scene(list(gt.image_names), cams.copy(), np.stack([_k(252.5, 320, 240)] * 4))
    assert evaluate_scene(pred, gt).focal_error_pct is None  # the prediction's sizes are unknown
    pred.image_sizes = [(320, 240)] * 4
    assert evaluate_scene(pred, gt).focal_error_pct == pytest.approx(1.0)

"""The matches stage: each backend on data with known answers, pair selection, verification, tracks, the
learned slot on random weights, masks, and the stage through the runner (artifacts, manifest, rerun)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from stages.matches import klt, sift
from stages.matches.features import BackendOutput, filter_matches_by_mask, merge_backends
from stages.matches.io import read_matches
from stages.matches.lightglue import LightGlueBackend, LightGlueParams, MissingWeightsError
from stages.matches.pairs import exhaustive_pairs, retrieval_pairs, select_pairs, sequential_pairs, vlad
from stages.matches.tracks import build_tracks
from stages.matches.verify import VerifyParams, verify_pair

#: 90th percentile end-point error, pixels, of realigned KLT tracks after 29 frames of a clean translation:
#: sub-pixel drift, below what frame-to-frame chaining alone gives
MAX_REALIGNED_DRIFT_PX = 0.07


def _texture(h: int = 240, w: int = 320, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 8, w // 8), dtype=np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
    for _ in range(60):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(3, 15)), int(rng.integers(0, 255)), -1)
    return cv2.GaussianBlur(img, (3, 3), 0)


def test_descriptor_matching_recovers_a_permutation_and_drops_ambiguous():
    rng = np.random.default_rng(1)
    d1 = rng.normal(size=(200, 128)).astype(np.float32)
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    perm = rng.permutation(200)
    d2 = d1[perm] + rng.normal(scale=0.02, size=(200, 128)).astype(np.float32)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    m = sift.match_descriptors(d1, d2, ratio=0.8)
    assert len(m) == 200
    assert np.array_equal(perm[m[:, 1]], m[:, 0])
    dup = np.concatenate([d2, d2[:50]])  # 50 exact duplicates: ratio test must reject those
    m2 = sift.match_descriptors(d1, dup, ratio=0.8)
    assert len(m2) == 150


def test_ratio_test_applies_in_both_directions():
    """Descriptor 0 of the first image has a near twin (row 1): the second image's match of row 0 is then
    ambiguous seen from the second image, and the cross-check drops it as COLMAP's does."""
    rng = np.random.default_rng(2)
    d1 = rng.normal(size=(100, 128)).astype(np.float32)
    d1[1] = d1[0] + rng.normal(scale=0.05, size=128)
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = d1[[0, *range(2, 100)]] + rng.normal(scale=0.02, size=(99, 128)).astype(np.float32)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    one_way = sift.match_descriptors(d1, d2, 0.8, mutual=False)
    assert [0, 0] in one_way.tolist()  # forward, row 0's nearest (d2[0]) is unambiguous
    both = sift.match_descriptors(d1, d2, 0.8)
    assert [0, 0] not in both.tolist() and len(both) == 98
    assert np.array_equal(both[:, 1] + 1, both[:, 0])  # the other 98 are right


def test_matching_equals_a_brute_force_two_sided_ratio_test():
    rng = np.random.default_rng(3)
    d1 = rng.normal(size=(300, 64)).astype(np.float32)
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = d1[rng.permutation(300)[:250]] + rng.normal(scale=0.08, size=(250, 64)).astype(np.float32)
    d2 = np.concatenate([d2, d2[:40] + rng.normal(scale=0.02, size=(40, 64)).astype(np.float32)])
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    dist = np.linalg.norm(d1[:, None] - d2[None], axis=2)

    def nearest(dm: np.ndarray) -> np.ndarray:
        order = np.argsort(dm, axis=1)
        r = np.arange(len(dm))
        return np.where(dm[r, order[:, 0]] < 0.8 * dm[r, order[:, 1]], order[:, 0], -1)

    fwd, back = nearest(dist), nearest(dist.T)
    expected = [[i, j] for i, j in enumerate(fwd) if j >= 0 and back[j] == i]
    got = sift.match_descriptors(d1, d2, 0.8)
    assert 100 < len(expected) < 250  # the premise: the ratio test drops some in each direction
    assert got.tolist() == expected


@pytest.mark.parametrize("upscale_below", [0, 1000])
def test_sift_keypoints_use_colmap_pixel_centres(upscale_below):
    """Isolated Gaussian blobs at known sub-pixel centres (cv2 convention: pixel centres at integers) are
    found at centre + 0.5 (COLMAP's convention) within 0.05 px, with and without our 2x upsampling."""
    h, w = 240, 320
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    centres = [(40.3, 50.7), (160.0, 120.0), (250.6, 60.2), (90.45, 190.8), (270.2, 180.35)]
    img = np.full((h, w), 40.0)
    for cx, cy in centres:
        img += 180.0 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 3.0**2))
    f = sift.detect(np.clip(img, 0, 255).astype(np.uint8), 1000, upscale_below=upscale_below)
    for cx, cy in centres:
        d = np.linalg.norm(f.keypoints - np.array([cx + 0.5, cy + 0.5]), axis=1)
        assert d.min() < 0.05, (cx, cy, d.min())


def test_sift_on_a_shifted_image_matches_with_the_known_shift():
    img = _texture()
    shifted = np.roll(img, (5, 9), axis=(0, 1))
    f1, f2 = sift.detect(img, 1000), sift.detect(shifted, 1000)
    m = sift.match_descriptors(f1.descriptors, f2.descriptors, 0.8)
    d = f2.keypoints[m[:, 1]] - f1.keypoints[m[:, 0]]
    inside = (f1.keypoints[m[:, 0], 0] < 300) & (f1.keypoints[m[:, 0], 1] < 230)
    assert inside.sum() > 50
    assert np.median(d[inside], axis=0) == pytest.approx([9, 5], abs=0.05)


def test_klt_tracks_a_translating_texture_and_reseeds():
    base = _texture(seed=3)
    grays = [np.roll(base, (0, 2 * k), axis=(0, 1)) for k in range(6)]
    out = klt.track(grays, klt.KltParams(max_corners=300))
    assert len(out.keypoints) == 6 and set(out.matches) == {(k, k + 1) for k in range(5)}
    for (i, j), m in out.matches.items():
        d = out.keypoints[j][m[:, 1]] - out.keypoints[i][m[:, 0]]
        assert len(m) > 150
        assert np.median(d, axis=0) == pytest.approx([2, 0], abs=0.05)
    # re-seeding keeps the number of corners near the cap
    assert min(len(k) for k in out.keypoints) > 250


def _follow(out: klt.BackendOutput, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) positions of the KLT tracks that live from frame 0 to frame n - 1."""
    idx = np.arange(len(out.keypoints[0]))
    start = out.keypoints[0].copy()
    for f in range(1, n):
        lut = dict(out.matches[(f - 1, f)].tolist())
        keep = [k for k, i in enumerate(idx) if i in lut]
        idx, start = np.array([lut[idx[k]] for k in keep]), start[keep]
    return start, out.keypoints[n - 1][idx]


def test_klt_anchor_realignment_keeps_long_tracks_on_the_true_motion():
    # 30 noisy frames of a texture drifting 0.37 px right and 0.21 px down per frame: after 29 steps a
    # chained tracker's sub-pixel errors add up; re-aligning against the first frame keeps each point on it
    rng = np.random.default_rng(5)
    base = cv2.normalize(
        cv2.GaussianBlur((rng.random((240, 320)) * 255).astype(np.float32), (0, 0), 2.0), None, 0, 255, cv2.NORM_MINMAX
    )
    shift, n = np.array([0.37, 0.21]), 30
    grays = [
        (
            cv2.warpAffine(base, np.float32([[1, 0, k * shift[0]], [0, 1, k * shift[1]]]), (320, 240))
            + rng.normal(0, 4, base.shape)
        )
        .clip(0, 255)
        .astype(np.uint8)
        for k in range(n)
    ]
    p90 = {}
    for a in (0.0, 0.5):
        out = klt.track(grays, klt.KltParams(max_corners=300, anchor_threshold=a))
        start, end = _follow(out, n)
        assert len(start) > 250  # realignment ends almost no track on a clean translation
        p90[a] = float(np.percentile(np.linalg.norm(end - (start + (n - 1) * shift), axis=1), 90))
    assert p90[0.5] < MAX_REALIGNED_DRIFT_PX
    assert p90[0.5] < p90[0.0] - 0.01


def test_klt_drops_points_inside_masks():
    base = _texture(seed=4)
    grays = [base, np.roll(base, 1, axis=1)]
    mask = np.zeros(base.shape, bool)
    mask[:, :160] = True
    out = klt.track(grays, klt.KltParams(max_corners=300), [mask, mask])
    assert (out.keypoints[0][:, 0] > 160).all() and (out.keypoints[1][:, 0] > 150).all()


def test_pair_selection_is_linear_for_ordered_frames_and_exhaustive_for_small_sets():
    assert len(exhaustive_pairs(10)) == 45
    assert len(sequential_pairs(100, 5)) == sum(min(5, 99 - i) for i in range(100))
    n50, _ = select_pairs(50, True, window=5, exhaustive_max=0, global_desc=None, loop_k=0, loop_min_similarity=0)
    n200, s = select_pairs(200, True, window=5, exhaustive_max=0, global_desc=None, loop_k=0, loop_min_similarity=0)
    assert s == "sequential+retrieval" and len(n200) / len(n50) == pytest.approx(4.0, rel=0.05)
    p, s = select_pairs(12, False, window=5, exhaustive_max=30, global_desc=None, loop_k=0, loop_min_similarity=0)
    assert s == "exhaustive" and len(p) == 66


def test_retrieval_finds_the_revisited_frame():
    rng = np.random.default_rng(0)
    words = [rng.normal(size=(300, 16)).astype(np.float32) for _ in range(20)]
    words[17] = words[2] + rng.normal(scale=0.01, size=words[2].shape).astype(np.float32)  # a loop closure
    g = vlad(words, n_words=8)
    pairs = retrieval_pairs(g, top_k=1, min_gap=5, min_similarity=0.5)
    assert (2, 17) in pairs
    assert all(j - i >= 5 for i, j in pairs)


def test_verification_keeps_inliers_and_rejects_outliers():
    rng = np.random.default_rng(0)
    k = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    x = np.c_[rng.uniform(-2, 2, (300, 2)), rng.uniform(4, 8, 300)]
    r = cv2.Rodrigues(np.array([0.0, 0.1, 0.02]))[0]
    t = np.array([0.5, 0.0, 0.1])

    def proj(pts):
        uv = pts @ k.T
        return uv[:, :2] / uv[:, 2:]

    p1, p2 = proj(x), proj(x @ r.T + t)
    p2 = p2 + rng.normal(scale=0.3, size=p2.shape)
    bad = np.arange(240, 300)
    p2[bad] = rng.uniform(0, 320, (60, 2))
    tv = verify_pair(p1, p2, VerifyParams())
    assert tv.F is not None
    assert tv.inliers[:240].mean() > 0.95
    assert tv.inliers[bad].mean() < 0.1
    assert tv.h_ratio < 0.7  # 3D points with depth range: not a homography
    assert verify_pair(p1[:10], p2[:10], VerifyParams()).n_inliers == 0


def test_tracks_union_find_counts_lengths_and_inconsistencies():
    matches = {
        (0, 1): np.array([[0, 0], [1, 1]]),
        (1, 2): np.array([[0, 0], [1, 2]]),
        (0, 2): np.array([[1, 1]]),  # links frame 2 keypoint 1 to the track already holding keypoint 2 of frame 2
    }
    _, tid, stats = build_tracks([3, 3, 3], matches)
    assert stats.n_tracks == 1 and stats.mean_length == 3.0
    assert stats.n_inconsistent == 1
    assert tid[0] == tid[3] == tid[6]


def test_merge_backends_offsets_indices_and_masks_filter():
    a = BackendOutput("a", [np.zeros((2, 2)), np.zeros((3, 2))], {(0, 1): np.array([[1, 2]])})
    b = BackendOutput("b", [np.ones((1, 2)) * 5, np.ones((2, 2)) * 5], {(0, 1): np.array([[0, 1]])})
    kp, m, per = merge_backends([a, b], 2)
    assert per[1][(0, 1)].tolist() == [[2, 4]]
    assert [len(k) for k in kp] == [3, 5]
    assert m[(0, 1)].tolist() == [[1, 2], [2, 4]]
    mask = np.zeros((10, 10), bool)
    mask[5, 5] = True
    kept = filter_matches_by_mask(kp, m, [mask, None])
    assert kept[(0, 1)].tolist() == [[1, 2]]


def _random_weights(tmp_path: Path, features: str = "disk") -> tuple[Path, Path]:
    """Randomly initialised LightGlue (for ``features``) and DISK state dicts saved as local weight files."""
    import kornia.feature as KF
    import torch

    torch.manual_seed(0)
    lg = tmp_path / f"lightglue_{features}_random.pth"
    torch.save(KF.LightGlue(None, input_dim=128, add_scale_ori=features == "sift").state_dict(), lg)
    disk = tmp_path / "disk_random.pth"
    torch.save(KF.DISK(desc_dim=128).state_dict(), disk)
    return lg, disk


def test_lightglue_missing_weights_is_a_typed_error_naming_the_key(tmp_path):
    with pytest.raises(MissingWeightsError, match=r"matches\.lightglue_weights"):
        LightGlueBackend(LightGlueParams("disk", None)).load()
    with pytest.raises(MissingWeightsError, match="file not found"):
        LightGlueBackend(LightGlueParams("disk", str(tmp_path / "nope.pth"))).load()
    lg, _ = _random_weights(tmp_path)
    with pytest.raises(MissingWeightsError, match=r"matches\.lightglue_detector_weights"):
        LightGlueBackend(LightGlueParams("disk", str(lg))).load()
    with pytest.raises(MissingWeightsError, match="does not fit"):
        LightGlueBackend(LightGlueParams("sift", str(lg))).load()


@pytest.mark.parametrize("features", ["disk", "sift"])
def test_lightglue_runs_on_random_weights(tmp_path, features):
    lg, disk = _random_weights(tmp_path, features)
    be = LightGlueBackend(LightGlueParams(features, str(lg), str(disk), max_keypoints=128, filter_threshold=0.0))
    be.load()
    rgb = cv2.cvtColor(_texture(128, 160), cv2.COLOR_GRAY2RGB)
    out = be.run([rgb, np.roll(rgb, 3, axis=1)], [(0, 1)])
    assert out.name == "lightglue" and len(out.keypoints) == 2
    m = out.matches[(0, 1)]
    assert m.ndim == 2 and m.shape[1] == 2
    assert 0 < len(out.keypoints[0]) <= 128
    if len(m):
        assert m[:, 0].max() < len(out.keypoints[0]) and m[:, 1].max() < len(out.keypoints[1])


# ---- the stage through the runner ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    from annotate.synth.writer import synth_clip

    root = tmp_path_factory.mktemp("synth")
    synth_clip(root, "static-orbit", seed=0, n_frames=12)
    return root


def run_stages(workdir: Path, sources: list[Path], stages: str, configs: dict | None = None):
    from annotate.inputs import parse_list
    from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
    from annotate.runner.driver import Driver
    from manifests.parquet_io import read_latest

    lst = workdir.parent / f"{workdir.name}.txt"
    lst.write_text("".join(f"{s}\n" for s in sources))
    pipeline = configured_pipeline(RunConfig(stages=configs or {}))
    summary = Driver(pipeline, select(stages, pipeline), workdir, make_executor("local", 0)).run(parse_list(lst))
    rows = {name: read_latest(workdir, name).to_pylist() for name in stages.split(",")}
    return summary, rows


def test_stage_writes_consistent_artifacts_and_a_rerun_does_nothing(synth_root, tmp_path):
    w = tmp_path / "w"
    _, rows = run_stages(w, [synth_root / "videos" / "static-orbit.mp4"], "ingest,matches")
    (row,) = rows["matches"]
    assert row["status"] == "ok", row["error"]
    assert row["ordered"] and row["pair_strategy"] == "sequential+retrieval"
    assert row["backends"] == "sift,klt"
    assert row["verified_pairs"] >= 11 and row["matches"] > 1000
    assert row["tracks"] > 300 and row["mean_track_length"] > 2.5
    data = read_matches(w / row["artifact_dir"])
    assert data.frames == [f"{k:05d}.png" for k in range(12)] and data.sources == list(range(12))
    assert sum(len(m) for m in data.matches.values()) == row["matches"]
    for (i, j), m in data.matches.items():
        assert m[:, 0].max() < len(data.keypoints[i]) and m[:, 1].max() < len(data.keypoints[j])
    # every written pair satisfies its fundamental matrix
    tv = {(p["i"], p["j"]): p for p in data.two_view}
    (i, j), m = next(iter(data.matches.items()))
    f = np.array(tv[(i, j)]["F"])
    x1 = np.c_[data.keypoints[i][m[:, 0]], np.ones(len(m))]
    x2 = np.c_[data.keypoints[j][m[:, 1]], np.ones(len(m))]
    lines = x1 @ f.T
    dist = np.abs(np.sum(lines * x2, axis=1)) / np.linalg.norm(lines[:, :2], axis=1)
    assert np.median(dist) < 1.0
    summary, rows2 = run_stages(w, [synth_root / "videos" / "static-orbit.mp4"], "ingest,matches")
    assert summary.tasks_run == 0
    assert rows2["matches"] == rows["matches"]


def test_stage_config_rejects_unknown_backend():
    from stages.base import ConfigError
    from stages.matches.stage import Config

    with pytest.raises(ConfigError, match="backends"):
        Config.from_dict({"backends": ["sift", "orb"]})


def test_threaded_detection_and_verification_give_the_serial_result(synth_root, tmp_path):
    video = synth_root / "videos" / "static-orbit.mp4"
    out = {}
    for threads in (1, 2):
        w = tmp_path / f"w{threads}"
        _, rows = run_stages(w, [video], "ingest,matches", {"matches": {"threads": threads}})
        (row,) = rows["matches"]
        assert row["status"] == "ok", row["error"]
        out[threads] = read_matches(w / row["artifact_dir"])
    a, b = out[1], out[2]
    assert set(a.matches) == set(b.matches) and len(a.matches) >= 11
    for p, m in a.matches.items():
        np.testing.assert_array_equal(m, b.matches[p])
    for ka, kb in zip(a.keypoints, b.keypoints, strict=True):
        np.testing.assert_array_equal(ka, kb)
    assert [t["inliers"] for t in a.two_view] == [t["inliers"] for t in b.two_view]

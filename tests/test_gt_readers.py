"""Ground-truth readers on the real cases in ../shared/data: counts, sizes, and geometric sanity checks
that pin each format's conventions (pose direction, axes, disparity sign, depth units)."""

from __future__ import annotations

import json
import shutil
import struct
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from annotate.evaluation import evaluate_scene
from annotate.gt import GTError, ReaderOptions, convert, detect_format, read_gt
from stages.common.geometry import camera_centers, project, unproject_depth
from stages.common.layout import Scene, read_scene

#: mean grey difference (0-255) of the Middlebury right image warped onto the left by its GT disparity: the
#: images' own photometric differences, well under what a wrong disparity sign or baseline gives
MAX_STEREO_WARP_GREY = 10.0
#: median relative depth difference of ICL-NUIM points transferred from frame 0 into frame 5's GT depth:
#: a right pose and depth convention agree to rendering noise
MAX_MEDIAN_DEPTH_TRANSFER_REL = 0.01

# case: (format, frames per the README, (width, height), options used for the conversion)
CASES: dict[str, tuple[str, int, tuple[int, int], ReaderOptions]] = {
    "strecha_fountain_p11": ("strecha", 11, (768, 512), ReaderOptions()),
    "middlebury_mvs_temple_sparse_ring": ("middlebury-mvs", 16, (640, 480), ReaderOptions()),
    "middlebury2014_motorcycle_stereo": ("middlebury-stereo", 2, (741, 500), ReaderOptions()),
    "kitti_odometry_seq_a": ("kitti", 51, (1226, 370), ReaderOptions()),
    "icl_nuim_livingroom1_clean_open3d": ("open3d-log", 100, (640, 480), ReaderOptions(max_frames=20)),
    "instant_ngp_fox": ("nerf-transforms", 50, (1080, 1920), ReaderOptions()),
}


def _case(shared_data: Path, name: str) -> Path:
    path = shared_data / name
    if not path.is_dir():
        pytest.skip(f"case {name} not found under {shared_data}")
    return path


@pytest.fixture(scope="session")
def converted(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Path]:
    """case name -> its unified-layout conversion (made once per session, format detected automatically)."""
    out_root = tmp_path_factory.mktemp("gt")
    done: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in done:
            fmt, _, _, options = CASES[name]
            result = convert(_case(shared_data, name), out_root / name, "auto", options)
            assert result.format == fmt
            done[name] = result.out
        return done[name]

    return get


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk, without decoding the pixels."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def _nearest_to_axes(cams: np.ndarray) -> np.ndarray:
    """World point minimising the summed squared distance to all optical axes (camera z axes)."""
    c, d = camera_centers(cams), cams[:, 2, :3]
    proj = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    return np.linalg.solve(proj.sum(0), (proj @ c[:, :, None]).sum(0)[:, 0])


def _project_all(scene: Scene, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    res = [project(k, t, point[None]) for k, t in zip(scene.intrinsics, scene.cam_from_worlds, strict=True)]
    return np.array([r[0][0] for r in res]), np.array([r[1][0] for r in res])


@pytest.mark.parametrize("name", list(CASES))
def test_case_converts_with_readme_counts_and_sizes(
    name: str, converted: Callable[[str], Path], shared_data: Path
) -> None:
    fmt, n_frames, (w, h), options = CASES[name]
    src = _case(shared_data, name)
    assert detect_format(src) == fmt
    cameras_only = read_gt(src, fmt, ReaderOptions(load_images=False))
    assert len(cameras_only) == n_frames
    # without decoding, the sizes come from the image files' headers: the size the intrinsics are in
    assert cameras_only.image_sizes == [(w, h)] * n_frames
    out = converted(name)
    scene = read_scene(out, load_images=False)
    assert len(scene) == (options.max_frames or n_frames)
    assert all(_png_size(out / "images" / n) == (w, h) for n in scene.image_names)
    assert scene.image_sizes == [(w, h)] * len(scene)
    assert scene.sources is not None
    assert [Path(s).stem + ".png" for s in scene.sources] == scene.image_names
    assert all((src / s).is_file() or any(src.glob(f"*/{s}")) for s in scene.sources)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["gt_format"] == fmt and set(meta["gt"]) == {"intrinsics", "poses", "depth"}


@pytest.mark.parametrize("name", list(CASES))
def test_gt_against_itself_is_perfect(name: str, converted: Callable[[str], Path]) -> None:
    scene = read_scene(converted(name), load_images=False)
    m = evaluate_scene(scene, scene, clip_id=name)
    assert m.auc3 == pytest.approx(100.0) and m.auc30 == pytest.approx(100.0) and m.rra5 == pytest.approx(100.0)
    assert m.focal_error_pct == pytest.approx(0.0, abs=1e-9)
    assert m.registered_fraction == 1.0
    if scene.depths is not None:
        assert m.delta125 == pytest.approx(100.0) and m.absrel == pytest.approx(0.0, abs=1e-9)
    else:
        assert m.delta125 is None and m.absrel is None


def test_strecha_axes_meet_in_front_and_camera_files_agree(converted: Callable[[str], Path], shared_data: Path) -> None:
    scene = read_scene(converted("strecha_fountain_p11"), load_images=False)
    uv, z = _project_all(scene, _nearest_to_axes(scene.cam_from_worlds))
    assert np.all((z > 8.0) & (z < 10.5))  # README: z ≈ 9–10 m
    assert np.abs(uv - [384, 256]).max() < 60  # near the centre of the 768x512 images
    from_files = read_gt(_case(shared_data, "strecha_fountain_p11"), "strecha", ReaderOptions(strecha_source="camera"))
    np.testing.assert_allclose(from_files.intrinsics, scene.intrinsics, atol=1e-9)  # c' = (c + 0.5)/4 - 0.5
    np.testing.assert_allclose(from_files.cam_from_worlds, scene.cam_from_worlds, atol=1e-9)
    assert from_files.intrinsics[0, 0, 2] == pytest.approx((1520.69 + 0.5) / 4 - 0.5)
    cams_only = read_gt(
        from_files.extra["source_dir"], "strecha", ReaderOptions(strecha_source="camera", load_images=False)
    )
    np.testing.assert_allclose(cams_only.intrinsics, scene.intrinsics, atol=1e-9)  # size from the PNG headers


def test_temple_bounding_box_centre_projects_into_every_view(converted: Callable[[str], Path]) -> None:
    scene = read_scene(converted("middlebury_mvs_temple_sparse_ring"), load_images=False)
    lo, hi = np.array([-0.073568, 0.021728, -0.012445]), np.array([0.028855, 0.181892, 0.062736])  # gt/README.txt
    uv, z = _project_all(scene, (lo + hi) / 2)
    assert np.all((z > 0.5) & (z < 0.62))  # README: z ≈ 0.56 m
    assert np.all((uv >= 0) & (uv < [640, 480]))
    uv, z = _project_all(scene, _nearest_to_axes(scene.cam_from_worlds))
    assert np.all(z > 0) and np.abs(uv - [320, 240]).max() < 40


def test_motorcycle_depth_warps_photo_consistently(converted: Callable[[str], Path], shared_data: Path) -> None:
    scene = read_scene(converted("middlebury2014_motorcycle_stereo"))
    left, right = (cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float32) for im in scene.images)
    depth = scene.depths[0].astype(np.float64)
    valid = depth > 0
    assert valid.sum() == 343274 and (scene.depths[1] == 0).all()  # README count; right view has no GT
    assert depth[valid].min() > 2.0 and depth.max() < 5.1
    np.testing.assert_allclose(scene.cam_from_worlds[1, :, 3], [-0.193001, 0, 0])
    pts = unproject_depth(scene.intrinsics[0], scene.cam_from_worlds[0], depth)[valid]
    uv, _ = project(scene.intrinsics[1], scene.cam_from_worlds[1], pts)
    disp = np.load(_case(shared_data, "middlebury2014_motorcycle_stereo") / "gt" / "motorcycle_disp.npz")["arr_0"]
    v, u = np.nonzero(valid)
    assert np.abs(uv[:, 0] - (u - disp[valid])).max() < 1e-3  # x_right = x_left - d, right cx = cx + doffs
    assert np.abs(uv[:, 1] - v).max() < 1e-6

    def warp_error(x_right: np.ndarray) -> float:
        mapx = np.full(left.shape, -1e4, np.float32)
        mapx[valid] = x_right
        mapy = np.mgrid[0 : left.shape[0], 0 : left.shape[1]][0].astype(np.float32)
        warped = cv2.remap(right, mapx, mapy, cv2.INTER_LINEAR, borderValue=np.nan)
        ok = valid & np.isfinite(warped)
        return float(np.abs(warped - left)[ok].mean())

    good = warp_error(uv[:, 0])
    assert good < MAX_STEREO_WARP_GREY
    assert warp_error(u + disp[valid]) > 3 * good  # opposite disparity sign
    assert warp_error(uv[:, 0] + 5) > 2 * good  # 5 px shifted baseline


def test_kitti_moves_forward_about_1_2_m_per_frame(converted: Callable[[str], Path]) -> None:
    scene = read_scene(converted("kitti_odometry_seq_a"), load_images=False)
    steps = np.diff(camera_centers(scene.cam_from_worlds), axis=0)
    lengths = np.linalg.norm(steps, axis=1)
    assert np.all((lengths > 1.1) & (lengths < 1.3))
    forward = scene.cam_from_worlds[0, 2, :3]  # first camera's +z in world coordinates
    assert np.all(steps @ forward / lengths > 0.99)
    np.testing.assert_allclose(scene.cam_from_worlds[0], np.eye(3, 4), atol=1e-9)
    assert scene.intrinsics[0, 0, 0] == pytest.approx(707.0912)


def test_icl_depth_reprojects_consistently(converted: Callable[[str], Path]) -> None:
    scene = read_scene(converted("icl_nuim_livingroom1_clean_open3d"), load_images=False)
    meta = json.loads((converted("icl_nuim_livingroom1_clean_open3d") / "meta.json").read_text())
    assert meta["pose_reference_only"] is True and meta["gt"]["depth"] == "gt"
    assert meta["trajectory"] == "reference/trajectory_first100.log"  # the log with one block per image
    np.testing.assert_allclose(scene.intrinsics[0], [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    src = Path(meta["source_dir"])
    given = read_gt(src, "open3d-log", ReaderOptions(load_images=False, max_frames=3, fx=500, fy=501, cx=320, cy=240))
    assert len(given) == 3 and given.intrinsics[2].tolist() == [[500, 0, 320], [0, 501, 240], [0, 0, 1]]

    def rel_errors(cam0: np.ndarray, cam5: np.ndarray) -> np.ndarray:
        pts = unproject_depth(scene.intrinsics[0], cam0, scene.depths[0].astype(np.float64))
        pts = pts[np.isfinite(pts[..., 0])]
        uv, z = project(scene.intrinsics[5], cam5, pts)
        px = np.round(uv).astype(int)
        inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < 640) & (px[:, 1] >= 0) & (px[:, 1] < 480)
        d5 = scene.depths[5][px[inside, 1], px[inside, 0]]
        return np.abs(z[inside][d5 > 0] - d5[d5 > 0]) / d5[d5 > 0]

    rel = rel_errors(scene.cam_from_worlds[0], scene.cam_from_worlds[5])
    assert np.median(rel) < MAX_MEDIAN_DEPTH_TRANSFER_REL and np.mean(rel < 0.02) > 0.9
    swapped = np.concatenate([scene.cam_from_worlds[:, :, :3], -scene.cam_from_worlds[:, :, 3:]], axis=2)
    assert np.median(rel_errors(swapped[0], swapped[5])) > 3 * np.median(rel)  # wrong pose direction is worse


def test_fox_cameras_look_at_the_scene_centre(converted: Callable[[str], Path]) -> None:
    out = converted("instant_ngp_fox")
    scene = read_scene(out, load_images=False)
    uv, z = _project_all(scene, _nearest_to_axes(scene.cam_from_worlds))
    assert np.all(z > 0)  # in front of every camera: the OpenGL -> OpenCV flip is right
    assert np.all((uv >= 0) & (uv < [1080, 1920]))
    meta = json.loads((out / "meta.json").read_text())
    assert meta["pose_scale"] == "sim3" and meta["images_undistorted"] is False
    assert meta["distortion"]["params"]["k1"] == pytest.approx(0.0578421)
    assert meta["skipped_frames"] == 17 and "0005.jpg" not in scene.sources
    assert scene.intrinsics[0, 0, 2] == pytest.approx(554.558 - 0.5)


def _write_colmap_text(model: Path, scene: Scene, camera_model: str = "PINHOLE") -> None:
    from scipy.spatial.transform import Rotation

    model.mkdir(parents=True)
    k = scene.intrinsics[0]
    extra = " 0.05 -0.01 0.001 0.002" if camera_model == "OPENCV" else ""
    (model / "cameras.txt").write_text(
        f"1 {camera_model} 768 512 {k[0, 0]} {k[1, 1]} {k[0, 2] + 0.5} {k[1, 2] + 0.5}{extra}\n"
    )
    lines = []
    for i, (name, cam) in enumerate(zip(scene.sources, scene.cam_from_worlds, strict=True)):
        x, y, z, w = Rotation.from_matrix(cam[:, :3]).as_quat()
        lines += [f"{i + 1} {w} {x} {y} {z} {cam[0, 3]} {cam[1, 3]} {cam[2, 3]} 1 {name}", ""]
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    (model / "points3D.txt").write_text("")


def test_colmap_text_and_binary_models(converted: Callable[[str], Path], shared_data: Path, tmp_path: Path) -> None:
    import pycolmap

    gt = read_scene(converted("strecha_fountain_p11"), load_images=False)
    images = str(_case(shared_data, "strecha_fountain_p11") / "images")
    _write_colmap_text(tmp_path / "txt" / "sparse" / "0", gt)
    pycolmap.Reconstruction(str(tmp_path / "txt" / "sparse" / "0")).write_binary(str(_mk(tmp_path / "bin")))
    for src in (tmp_path / "txt", tmp_path / "bin"):
        assert detect_format(src) == "colmap"
        result = convert(src, tmp_path / f"out_{src.name}", "colmap", ReaderOptions(image_dir=images))
        scene = read_scene(result.out, load_images=False)
        # Strecha's R has 6 digits, slightly off orthonormal; the quaternion round trip makes it exact
        np.testing.assert_allclose(scene.cam_from_worlds, gt.cam_from_worlds, atol=2e-6)
        np.testing.assert_allclose(scene.intrinsics, gt.intrinsics, atol=1e-9)  # -0.5 px principal point
        assert scene.sources == gt.sources and evaluate_scene(scene, gt).auc3 == pytest.approx(100.0)
    _write_colmap_text(tmp_path / "dist", gt, "OPENCV")
    dist = read_gt(tmp_path / "dist", "colmap", ReaderOptions(load_images=False))
    assert dist.extra["distortion"]["per_camera"]["1"]["params"]["k1"] == pytest.approx(0.05)


def _mk(p: Path) -> Path:
    p.mkdir(parents=True)
    return p


def test_unified_copy_and_max_frames(converted: Callable[[str], Path], tmp_path: Path) -> None:
    src = converted("middlebury2014_motorcycle_stereo")
    full = read_scene(src)
    assert detect_format(src) == "unified"
    one = read_scene(convert(src, tmp_path / "one", "unified", ReaderOptions(max_frames=1)).out)
    assert len(one) == 1 and one.image_names == full.image_names[:1]
    np.testing.assert_array_equal(one.depths[0], full.depths[0])
    np.testing.assert_array_equal(one.images[0], full.images[0])
    assert one.extra["gt_format"] == "middlebury-stereo"


def test_middlebury_native_calib_txt_and_pfm(
    converted: Callable[[str], Path], shared_data: Path, tmp_path: Path
) -> None:
    case = _case(shared_data, "middlebury2014_motorcycle_stereo")
    shutil.copy(case / "images" / "motorcycle_left.png", tmp_path / "im0.png")
    shutil.copy(case / "images" / "motorcycle_right.png", tmp_path / "im1.png")
    disp = np.load(case / "gt" / "motorcycle_disp.npz")["arr_0"]
    with open(tmp_path / "disp0.pfm", "wb") as f:  # PFM: rows bottom-up, negative scale = little endian
        f.write(b"Pf\n741 500\n-1.0\n" + np.flipud(disp).astype("<f4").tobytes())
    f, cx, cy, doffs = 994.978, 311.193, 254.877, 31.086
    (tmp_path / "calib.txt").write_text(
        f"cam0=[{f} 0 {cx}; 0 {f} {cy}; 0 0 1]\ncam1=[{f} 0 {cx + doffs}; 0 {f} {cy}; 0 0 1]\n"
        f"doffs={doffs}\nbaseline=193.001\nwidth=741\nheight=500\n"
    )
    native = read_gt(tmp_path, "auto")
    ref = read_scene(converted("middlebury2014_motorcycle_stereo"))
    np.testing.assert_allclose(native.depths, ref.depths, rtol=1e-6)
    np.testing.assert_allclose(native.intrinsics, ref.intrinsics, atol=1e-9)
    np.testing.assert_allclose(native.cam_from_worlds, ref.cam_from_worlds, atol=1e-12)


def test_bad_sources_give_clear_errors(shared_data: Path, tmp_path: Path) -> None:
    with pytest.raises(GTError, match="not a directory"):
        read_gt(tmp_path / "missing")
    with pytest.raises(GTError, match="no known ground-truth format"):
        detect_format(tmp_path)
    with pytest.raises(GTError, match=r"no \*.camera files|no gt/cameras.json"):
        read_gt(_case(shared_data, "kitti_odometry_seq_a"), "strecha")
    (tmp_path / "keep" / "data").mkdir(parents=True)
    with pytest.raises(GTError, match="refusing to replace"):
        convert(_case(shared_data, "middlebury2014_motorcycle_stereo"), tmp_path / "keep")
    assert (tmp_path / "keep" / "data").is_dir()
    with pytest.raises(GTError, match="all of fx, fy, cx, cy"):
        ReaderOptions(fx=500.0)

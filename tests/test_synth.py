"""Synthetic scenes: every preset renders, its ground truth is self-consistent, and it lands on disk
in the layout the pipeline reads (mp4 + frames + unified-layout GT)."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from annotate.synth.clip import SynthClip, render_preset
from annotate.synth.meshes import box, floor, quad
from annotate.synth.movers import Mover, Walk
from annotate.synth.presets import PRESET_NAMES, PRESETS, Verdict, get_preset
from annotate.synth.render import SceneGeometry, render_view
from annotate.synth.textures import default_bank
from annotate.synth.trajectories import look_at
from annotate.synth.video import decode_frames
from annotate.synth.worlds import WORLDS, World, distinct_surfaces
from annotate.synth.writer import clip_paths, is_complete, load_frames, synth_clip
from stages.common.geometry import camera_centers, project, rotation_angle_deg, unproject_depth
from stages.common.layout import read_scene

SIZE = (160, 120)
N = 6
DYNAMIC = {"dynamic-people", "static-camera-dynamic"}
EXPECTED = {
    "static-orbit": Verdict.ACCEPT,
    "static-forward": Verdict.ACCEPT,
    "static-wide": Verdict.ACCEPT,
    "rotation-only": Verdict.REJECT_SOFT,
    "zoom": Verdict.ACCEPT,
    "dynamic-people": Verdict.ACCEPT,
    "static-camera-dynamic": Verdict.REJECT_SOFT,
    "shot-cut": Verdict.REJECT_HARD,
    "dissolve": Verdict.REJECT_HARD,
    "fast-pan": Verdict.REJECT_SOFT,
    "occluder": Verdict.REJECT_HARD,
    "motion-blur": Verdict.REJECT_HARD,
    "overlay": Verdict.REJECT_HARD,
    "textureless": Verdict.REJECT_SOFT,
    "repetitive": Verdict.REJECT_SOFT,
}


@pytest.fixture(scope="module")
def clips() -> dict[str, SynthClip]:
    return {name: render_preset(name, seed=0, n_frames=N, size=SIZE) for name in PRESET_NAMES}


def reprojection(clip: SynthClip, i: int, j: int, tol: float = 0.03) -> tuple[float, np.ndarray]:
    """Warp frame i's depth into frame j with the GT cameras. Returns (co-visible share of frame i's
    static valid pixels that land inside frame j, relative depth errors of the co-visible ones).
    Frame j's depth is interpolated bilinearly in inverse depth (exact on planes) from 4 neighbours
    that are valid, static and agree within ``tol``; co-visible = reprojected z within ``tol``."""
    d_i, d_j = clip.depths[i].astype(np.float64), clip.depths[j].astype(np.float64)
    h, w = d_i.shape
    pts = unproject_depth(clip.intrinsics[i], clip.cam_from_worlds[i], d_i).reshape(-1, 3)
    src = (d_i > 0).reshape(-1) & ~clip.dynamic_masks[i].reshape(-1)
    uv, z = project(clip.intrinsics[j], clip.cam_from_worlds[j], np.nan_to_num(pts))
    x, y = uv[:, 0], uv[:, 1]
    inside = src & (z > 0) & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    x0 = np.clip(np.floor(np.nan_to_num(x)).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(np.nan_to_num(y)).astype(int), 0, h - 2)
    fx, fy = x - x0, y - y0
    corners = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
    nb = np.stack([d_j[c] for c in corners], -1)
    nb_dyn = np.any(np.stack([clip.dynamic_masks[j][c] for c in corners], -1), -1)
    good = inside & (nb > 0).all(-1) & ~nb_dyn & (nb.max(-1) < nb.min(-1) * (1 + tol))
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], -1)
    z_j = 1.0 / (wts / np.where(nb > 0, nb, 1.0)).sum(-1)
    rel = np.abs(z - z_j) / z_j
    cov = good & (rel < tol)
    return cov.sum() / max(inside.sum(), 1), rel[cov]


def _pairs(clip: SynthClip) -> list[tuple[int, int]]:
    cuts = set(clip.shot_cuts)
    fwd = [(i, i + 1) for i in range(len(clip) - 1) if i + 1 not in cuts]
    return fwd + [(j, i) for i, j in fwd]


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_preset_shapes_and_meta(clips, name):
    c = clips[name]
    w, h = SIZE
    assert len(c) == N
    assert c.images.shape == (N, h, w, 3) and c.images.dtype == np.uint8
    assert c.depths.shape == (N, h, w) and c.depths.dtype == np.float32
    assert c.dynamic_masks.shape == c.valid_masks.shape == (N, h, w)
    assert c.cam_from_worlds.shape == (N, 3, 4) and c.intrinsics.shape == (N, 3, 3)
    valid = (c.depths > 0).mean()
    assert 0.6 < valid <= 1.0, valid  # mostly surfaces
    if name in ("static-orbit", "static-forward", "rotation-only"):
        assert valid < 0.98  # the sky (no surface) is invalid depth
    assert np.all(c.depths[c.depths > 0] < 60.0)
    np.testing.assert_allclose(c.intrinsics[:, 0, 2], (w - 1) / 2)
    np.testing.assert_allclose(c.intrinsics[:, 1, 2], (h - 1) / 2)
    r = c.cam_from_worlds[:, :, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    m = c.meta
    assert m["preset"] == name and m["seed"] == 0 and m["size"] == list(SIZE) and m["n_frames"] == N
    assert m["expected_verdict"] == EXPECTED[name]
    assert m["dynamic"] is (name in DYNAMIC)
    assert 10 <= m["fps"] <= 30
    assert c.image_names == [f"{i:05d}.png" for i in range(N)]
    json.dumps(m)  # JSON-able


def test_catalogue_matches_the_verdict_table():
    assert set(PRESET_NAMES) == set(EXPECTED)
    assert {n: p.verdict for n, p in PRESETS.items()} == EXPECTED
    assert {n for n, p in PRESETS.items() if p.dynamic} == DYNAMIC
    assert PRESETS["static-wide"].n_frames <= 10
    assert all(24 <= p.n_frames <= 48 for n, p in PRESETS.items() if n != "static-wide")
    with pytest.raises(KeyError, match="known"):
        get_preset("nope")


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_depth_agrees_with_cameras(clips, name):
    c = clips[name]
    shares, errs = [], []
    for i, j in _pairs(c):
        share, rel = reprojection(c, i, j)
        shares.append(share)
        errs.append(rel)
    rel = np.concatenate(errs)
    assert min(shares) > 0.2, shares
    assert np.mean(shares) > 0.4, shares
    assert np.median(rel) < 1e-3
    assert np.percentile(rel, 90) < 5e-3


def test_reprojection_check_detects_wrong_geometry(clips):
    c = clips["static-orbit"]
    _, rel = reprojection(c, 0, 1)
    assert np.median(rel) < 1e-5
    cams = c.cam_from_worlds.copy()
    cams[1, 2, 3] -= 0.10  # camera 1 moved 10 cm forward along its optical axis
    _, rel = reprojection(replace(c, cam_from_worlds=cams), 0, 1)
    assert np.median(rel) > 5e-3
    depths = c.depths.copy()
    depths[0] *= np.float32(1.01)  # frame 0's depth 1 % too far
    _, rel = reprojection(replace(c, depths=depths), 0, 1)
    assert np.median(rel) > 5e-3


def test_depth_is_z_depth_at_pixel_centres():
    # Camera = world frame (OpenCV axes). A plane at z = 5 covering x >= 0: the ray through pixel u
    # has x = (u - cx) / f * 5, so exactly the columns u >= cx = 79.5 hit it, all at z-depth 5.
    world = World("test", [quad((0.0, -20.0, 5.0), (20.0, 0.0, 0.0), (0.0, 40.0, 0.0), "flat")])
    geom = SceneGeometry(world, default_bank())
    k = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])
    view = render_view(geom, 0.0, k, np.hstack([np.eye(3), np.zeros((3, 1))]), 160, 120)
    assert np.all(view.depth[:, 80:] == np.float32(5.0))
    assert np.all(view.depth[:, :80] == 0.0)
    assert not view.dynamic.any()


def test_texture_mapping_follows_barycentrics():
    # A 2 x 2 m quad at z = 4 carries the 8 x 8 checker: texture u = (x + 1) / 2, v = (y + 1) / 2.
    world = World("test", [quad((-1.0, -1.0, 4.0), (2.0, 0.0, 0.0), (0.0, 2.0, 0.0), "checker")])
    geom = SceneGeometry(world, default_bank())
    k = np.array([[300.0, 0, 79.5], [0, 300.0, 59.5], [0, 0, 1]])
    view = render_view(geom, 0.0, k, np.hstack([np.eye(3), np.zeros((3, 1))]), 160, 120, supersample=1)
    vv, uu = np.mgrid[0:120, 0:160]
    tu = ((uu - 79.5) / 300 * 4 + 1) / 2
    tv = ((vv - 59.5) / 300 * 4 + 1) / 2
    cu, cv = tu * 8, tv * 8
    on_quad = (tu > 0.01) & (tu < 0.99) & (tv > 0.01) & (tv < 0.99)
    away = on_quad & (np.abs(cu - np.round(cu)) > 0.2) & (np.abs(cv - np.round(cv)) > 0.2)  # off the cell borders
    white = ((np.floor(cu) + np.floor(cv)) % 2 == 0) & away
    black = ((np.floor(cu) + np.floor(cv)) % 2 == 1) & away
    lum = view.image.mean(-1)
    assert white.sum() > 2000 and black.sum() > 2000
    assert lum[white].min() > 2.5 * lum[black].max()


def test_mover_depth_and_mask_follow_its_path():
    # A 0.35 x 0.5 x 1.8 m box walks along +x at 1 m/s from x = -1, 4 m in front of a camera at
    # height 1 m looking along +y: at t = 1 s its front face (y = 3.75) is straight ahead.
    person = Mover(box((0.0, 0.0, 0.0), (0.35, 0.5, 1.8), "astronaut"), Walk((-1.0, 4.0), (1.0, 0.0), 0.0, 0.0))
    world = World("test", [floor(-10, 10, -10, 20, "gravel", 1.0)], [person])
    geom = SceneGeometry(world, default_bank())
    k = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])
    cam = look_at(np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 1.0]))
    at1 = render_view(geom, 1.0, k, cam, 160, 120)
    np.testing.assert_allclose(at1.depth[55:65, 75:85], 3.75, rtol=1e-6)
    assert at1.dynamic[55:65, 75:85].all()
    assert 0.01 < at1.dynamic.mean() < 0.2
    at0 = render_view(geom, 0.0, k, cam, 160, 120)
    assert not at0.dynamic[55:65, 75:85].any()
    cols = np.flatnonzero(at0.dynamic.any(axis=0))
    # at t = 0 the box spans x in [-1.175, -0.825]: its left edge is nearest at y = 3.75, its right
    # edge is seen up to the back of the side face, y = 4.25; pixel centres sit at integer columns
    assert cols.min() == np.ceil(79.5 - 100 * 1.175 / 3.75)
    assert cols.max() == np.floor(79.5 - 100 * 0.825 / 4.25)


def test_same_seed_same_arrays_other_seed_differs():
    for name in ("static-orbit", "dynamic-people"):
        a = render_preset(name, seed=3, n_frames=3, size=(96, 72))
        b = render_preset(name, seed=3, n_frames=3, size=(96, 72))
        for field in ("images", "depths", "dynamic_masks", "valid_masks", "cam_from_worlds", "intrinsics"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), (name, field)
        assert a.meta == b.meta
        other = render_preset(name, seed=4, n_frames=3, size=(96, 72))
        assert np.abs(other.images.astype(int) - a.images).mean() > 5


def test_rotation_only_has_no_translation(clips):
    c = clips["rotation-only"]
    centres = camera_centers(c.cam_from_worlds)
    assert np.abs(centres - centres[0]).max() < 1e-9
    rel = c.cam_from_worlds[-1, :, :3] @ c.cam_from_worlds[0, :, :3].T
    assert rotation_angle_deg(rel) > 60.0
    for name in ("static-orbit", "static-forward", "dynamic-people"):
        spread = np.linalg.norm(
            camera_centers(clips[name].cam_from_worlds) - camera_centers(clips[name].cam_from_worlds)[0], axis=1
        )
        assert spread.max() > 1.0, name


def test_zoom_changes_focal_length_only(clips):
    c = clips["zoom"]
    f = c.intrinsics[:, 0, 0]
    assert np.all(np.diff(f) > 0) and f[-1] / f[0] > 2.0
    assert np.array_equal(c.cam_from_worlds, np.broadcast_to(c.cam_from_worlds[0], c.cam_from_worlds.shape))
    assert c.meta["zoom"] is True and "zoom" in c.meta["notes"]
    for name in PRESET_NAMES:
        if name != "zoom":
            assert np.ptp(clips[name].intrinsics[:, 0, 0]) == 0, name


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_dynamic_masks(clips, name):
    m = clips[name].dynamic_masks
    if name in DYNAMIC:
        per_frame = m.mean(axis=(1, 2))
        assert np.mean(per_frame > 0) >= 0.8 and m.mean() > 0.005, per_frame
        assert np.all(clips[name].depths[m] > 0)
    else:
        assert not m.any()


def test_fixed_camera_depth_changes_only_under_movers(clips):
    c = clips["static-camera-dynamic"]
    changed_any = False
    for i in range(len(c) - 1):
        changed = c.depths[i] != c.depths[i + 1]
        changed_any |= bool(changed.any())
        assert not (changed & ~(c.dynamic_masks[i] | c.dynamic_masks[i + 1])).any()
    assert changed_any


def test_shot_cut_is_where_frames_jump(clips):
    assert clips["shot-cut"].shot_cuts == [N // 2]
    c = render_preset("shot-cut", size=(96, 72))  # default frame count: small steps within a shot
    (cut,) = c.shot_cuts
    assert cut == c.meta["shots"][1]["start"] == round(len(c) / 2)
    diffs = np.abs(np.diff(c.images.astype(np.float32), axis=0)).mean(axis=(1, 2, 3))
    assert int(np.argmax(diffs)) + 1 == cut
    others = np.delete(diffs, cut - 1)
    assert diffs[cut - 1] > 2.0 * others.max(), diffs
    for name in PRESET_NAMES:
        if name not in ("shot-cut", "dissolve"):
            assert clips[name].shot_cuts == [], name


def test_dissolve_frames_blend_both_shots():
    """The 10-frame cross-fade: its frames have no valid pixel, and its middle frame sits between the
    outgoing and incoming shot (the mean grey of a blend is the blend of the means)."""
    c = render_preset("dissolve", size=(96, 72))
    ((a, b),) = c.meta["dissolves"]
    assert b - a == 10 and a < c.shot_cuts[0] < b
    assert not c.valid_masks[a:b].any() and c.valid_masks[a - 1].any() and c.valid_masks[b].any()
    hard = render_preset(replace(get_preset("dissolve"), dissolve=0), size=(96, 72))
    assert np.array_equal(c.images[: a - 1], hard.images[: a - 1])  # the pure shots are the hard-cut clip's
    diff = np.abs(c.images[a + 4 : a + 6].astype(np.float32) - hard.images[a + 4 : a + 6]).mean()
    assert diff > 10.0  # grey levels: the middle of the fade is neither shot


def test_occluder_covers_the_lens_for_a_few_frames_and_exposure_ramps():
    occ = render_preset("occluder", size=(96, 72))
    cover = np.asarray(occ.meta["occluder"]["coverage"])
    assert cover.max() > 0.4 and (cover > 0.05).sum() <= 4 and cover[0] == cover[-1] == 0.0
    assert occ.valid_masks[int(np.argmax(cover))].mean() <= 1.0 - cover.max() + 0.05  # no valid pixel under it
    pan = render_preset("fast-pan", size=(96, 72))
    yaw = [np.degrees(np.arctan2(c[2, 0], c[2, 1])) for c in pan.cam_from_worlds]
    assert np.median(np.abs(np.diff(yaw))) == pytest.approx(10.0, abs=0.1)  # degrees per frame
    centres = [-c[:, :3].T @ c[:, 3] for c in pan.cam_from_worlds]
    assert np.ptp(np.stack(centres), axis=0).max() < 1e-9  # metres: rotation about one fixed centre
    assert pan.meta["exposure"] == {"gain0": 0.7, "gain1": 1.3}


def test_overlay_is_static_and_recorded(clips):
    c = clips["overlay"]
    x0, y0, x1, y1 = c.meta["overlay_box"]
    assert 0 <= x0 < x1 <= SIZE[0] and 0 <= y0 < y1 <= SIZE[1]
    box = c.images[:, y0:y1, x0:x1]
    assert np.array_equal(box, np.broadcast_to(box[0], box.shape))
    assert not c.valid_masks[:, y0:y1, x0:x1].any()
    rest = c.images.astype(np.float32).copy()
    rest[:, y0:y1, x0:x1] = 0
    assert np.abs(np.diff(rest, axis=0)).mean() > 3  # the scene behind moves
    assert all(clips[n].meta["overlay_box"] is None for n in PRESET_NAMES if n != "overlay")


def _sharpness(images: np.ndarray) -> float:
    return float(np.mean([cv2.Laplacian(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var() for im in images]))


def test_motion_blur_blurs_and_keeps_centre_ground_truth(clips):
    c = clips["motion-blur"]
    sharp = render_preset(replace(get_preset("motion-blur"), blur=None), n_frames=N, size=SIZE)
    assert _sharpness(c.images) < 0.4 * _sharpness(sharp.images)
    assert np.array_equal(c.depths, sharp.depths)  # GT = the centre sub-frame
    assert np.array_equal(c.cam_from_worlds, sharp.cam_from_worlds)
    assert c.meta["motion_blur"]["subframes"] >= 3


def test_textureless_has_little_image_gradient(clips):
    def grad(images: np.ndarray) -> float:
        g = [np.abs(cv2.Sobel(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), cv2.CV_32F, 1, 0)) for im in images]
        return float(np.median(np.stack(g)))

    assert grad(clips["textureless"].images) < 0.25 * grad(clips["static-orbit"].images)


def test_repetitive_world_uses_one_periodic_texture():
    world = WORLDS["repeat_hall"](np.random.default_rng(0), 0)
    textures = {m.texture for m in world.static}
    assert len(textures) == 1 and textures <= {"checker", "bricks"}
    assert world.periodic and distinct_surfaces(world, np.random.default_rng(1)) is world


def test_distinct_surfaces_give_every_surface_its_own_texture_window():
    """Photos stretched over a surface show a 30-50 % window (mirrored or not) at a random place; a
    repeating floor is paved one cell per repeat, each cell at its own phase, over the same area."""
    rng = np.random.default_rng(3)
    world = WORLDS["room"](rng, 0)
    out = distinct_surfaces(world, np.random.default_rng(4))
    assert len(out.static) == len(world.static) and out.movers is world.movers
    for before, after in zip(world.static, out.static, strict=True):
        if float(before.uvs.max()) <= 1.0:  # stretched once: a window inside the image, 30-50 % of each side
            span = np.abs(after.uvs.reshape(-1, 2).max(0) - after.uvs.reshape(-1, 2).min(0))
            assert np.all(span >= 0.3 - 1e-9) and np.all(span <= 0.5 + 1e-9)
            assert after.uvs.min() >= -1e-9 and after.uvs.max() <= 1.0 + 1e-9
    ground_before, ground = world.static[0], out.static[0]
    su, sv = ground_before.uvs.reshape(-1, 2).max(0)
    assert len(ground.triangles) == 2 * int(np.ceil(su)) * int(np.ceil(sv))

    def area(m):
        p = m.vertices[m.triangles]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()

    assert area(ground) == pytest.approx(area(ground_before), rel=1e-9)
    lo, hi = ground_before.vertices.min(0), ground_before.vertices.max(0)
    assert np.all(ground.vertices >= lo - 1e-9) and np.all(ground.vertices <= hi + 1e-9)
    # no two cells share a texture phase (an exact lattice would repeat one phase everywhere)
    phases = {tuple(np.round(uv[0] % 1.0, 6)) for uv in ground.uvs[::2]}  # first corner of each cell
    assert len(phases) == len(ground.triangles) // 2


def test_written_clip_matches_render_and_video_decodes(tmp_path):
    paths = synth_clip(tmp_path, "dynamic-people", seed=0, n_frames=N, size=SIZE)
    assert paths.rendered and is_complete(tmp_path, "dynamic-people")
    ref = render_preset("dynamic-people", seed=0, n_frames=N, size=SIZE)
    scene = read_scene(paths.gt)
    assert scene.image_names == ref.image_names == sorted(p.name for p in paths.frames.glob("*.png"))
    assert scene.sources == list(range(N))
    assert np.array_equal(np.stack(scene.images), ref.images)
    assert np.array_equal(scene.depths, ref.depths)
    assert np.array_equal(scene.dynamic_masks, ref.dynamic_masks)
    assert np.array_equal(scene.masks, ref.valid_masks)
    assert np.array_equal(scene.cam_from_worlds, ref.cam_from_worlds)
    assert np.array_equal(scene.intrinsics, ref.intrinsics)
    assert scene.extra["expected_verdict"] == "ACCEPT" and scene.extra["dynamic"] is True
    pngs = load_frames(paths.frames)
    assert np.array_equal(pngs, ref.images)
    video = decode_frames(paths.video)
    assert video.shape == pngs.shape
    err = np.abs(video.astype(np.float32) - pngs).mean(axis=(1, 2, 3))
    assert err.max() < 5.0, err
    # decoded frame i is frame i, not a neighbour
    cross = np.abs(video[:, None].astype(np.float32) - pngs[None]).mean(axis=(2, 3, 4))
    assert np.array_equal(cross.argmin(axis=1), np.arange(N))
    # a rerun with the same parameters keeps the clip; a different seed replaces it
    assert not synth_clip(tmp_path, "dynamic-people", seed=0, n_frames=N, size=SIZE).rendered
    again = synth_clip(tmp_path, "dynamic-people", seed=1, n_frames=N, size=SIZE)
    assert again.rendered and json.loads((again.gt / "meta.json").read_text())["seed"] == 1


def test_same_seed_gives_byte_identical_files(tmp_path):
    def files(root: Path) -> dict[str, bytes]:
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    for d in ("a", "b"):
        synth_clip(tmp_path / d, "overlay", seed=5, n_frames=4, size=(96, 64))
    a, b = files(tmp_path / "a"), files(tmp_path / "b")
    assert len(a) > 20 and a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_failed_write_leaves_no_half_clip(tmp_path, monkeypatch):
    import annotate.synth.writer as writer

    def boom(*args, **kwargs):
        raise RuntimeError("encoder died")

    monkeypatch.setattr(writer, "encode_png_dir", boom)
    with pytest.raises(RuntimeError, match="encoder died"):
        synth_clip(tmp_path, "zoom", n_frames=4, size=(64, 48))
    p = clip_paths(tmp_path, "zoom")
    assert not p.video.exists() and not p.frames.exists() and not p.gt.exists()
    assert list(tmp_path.glob(".synth-tmp-*")) == []


def _cli(argv: list[str]) -> int:
    from annotate.commands import synth as synth_command

    parser = argparse.ArgumentParser(prog="annotate")
    synth_command.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["synth", *argv])
    return args.func(args)


def test_cli_suite_writes_every_clip_and_the_lists(tmp_path, capsys):
    assert _cli([str(tmp_path), "--suite", "--frames", "4", "--size", "64x48", "--seed", "2"]) == 0
    videos = (tmp_path / "videos.txt").read_text().splitlines()
    frames = (tmp_path / "frames.txt").read_text().splitlines()
    assert videos[0].startswith("#")
    assert [v for v in videos if not v.startswith("#")] == [f"videos/{n}.mp4" for n in PRESET_NAMES]
    assert [f for f in frames if not f.startswith("#")] == [f"frames/{n}" for n in PRESET_NAMES]
    for n in PRESET_NAMES:
        assert is_complete(tmp_path, n)
        assert len(list((tmp_path / "frames" / n).glob("*.png"))) == 4
        meta = json.loads((tmp_path / "gt" / n / "meta.json").read_text())
        assert meta["seed"] == 2 and meta["size"] == [64, 48]
    assert json.loads((tmp_path / "gt" / "shot-cut" / "meta.json").read_text())["shot_cuts"] == [2]
    assert len(decode_frames(tmp_path / "videos" / "motion-blur.mp4")) == 4
    assert "videos.txt" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["OUT", "--preset", "zoom", "--size", "65x48"], "even"),
        (["OUT", "--preset", "nope"], "unknown preset"),
        (["OUT", "--suite", "--frames", "3"], "too few"),
        (["--preset", "zoom"], "OUT"),
    ],
)
def test_cli_user_errors(tmp_path, argv, message):
    from annotate.cli import CLIError

    argv = [str(tmp_path / a) if a == "OUT" else a for a in argv]
    with pytest.raises(CLIError, match=message):
        _cli(argv)

"""PatchMatch core on a textured fronto-parallel plane seen by two cameras with known depth.

Camera 1 sits ``B`` to the right of camera 0 (same rotation), the plane is at z = ``Z`` in camera 0, so a
point at column u in image 0 is at u - fx B / Z = u - 8 in image 1: image 1 is image 0 shifted by 8 pixels.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from stages.mvs.cost import CostOptions, ViewGeometry, aggregate, patch_offsets, ref_patches, view_costs
from stages.mvs.patchmatch import PatchMatchOptions, run_patchmatch
from stages.mvs.propagation import (
    PropagationOptions,
    checkerboard,
    first_min,
    patchmatch_sweeps,
    transfer_depth,
)
from stages.mvs.views import ViewOptions, depth_ranges_cameras, select_sources_cameras

H, W, FX, B, Z, SHIFT = 40, 56, 80.0, 0.2, 2.0, 8
CPU = torch.device("cpu")


def _texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.0)
    return ((t - t.min()) / (t.max() - t.min()) * 255).astype(np.uint8)


def _pair() -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    tex = _texture(H, W + SHIFT)
    images = [tex[:, :W], tex[:, SHIFT : SHIFT + W]]
    k = np.array([[FX, 0, (W - 1) / 2], [0, FX, (H - 1) / 2], [0, 0, 1.0]])
    cams = np.zeros((2, 3, 4))
    cams[:, :, :3] = np.eye(3)
    cams[1, 0, 3] = -B  # camera-from-world: camera 1's centre is at x = +B
    return images, np.stack([k, k]), cams


def _views(images: list[np.ndarray], ks: np.ndarray, depths: torch.Tensor | None = None) -> ViewGeometry:
    return ViewGeometry(
        k_inv=torch.tensor(np.linalg.inv(ks[0]), dtype=torch.float32),
        k_src=torch.tensor(ks[1:], dtype=torch.float32),
        r=torch.eye(3)[None],
        t=torch.tensor([[-B, 0.0, 0.0]]),
        images=torch.tensor(images[1][None, None] / 255.0, dtype=torch.float32),
        depths=depths,
    )


def _interior() -> torch.Tensor:
    """Flat indices of pixels whose patch and match lie inside both images."""
    y, x = np.mgrid[0:H, 0:W]
    ok = (x >= SHIFT + 5) & (x < W - 5) & (y >= 5) & (y < H - 5)
    return torch.tensor(np.flatnonzero(ok))


def test_true_plane_has_the_lowest_cost() -> None:
    images, ks, _ = _pair()
    opts = CostOptions()
    offsets = patch_offsets(opts, CPU)
    pix = _interior()
    gray = torch.tensor(images[0] / 255.0, dtype=torch.float32)
    ref = ref_patches(gray, pix, offsets, opts)
    views = _views(images, ks)
    m = len(pix)
    fronto = torch.tensor([[0.0, 0.0, -1.0]]).repeat(m, 1)
    true = view_costs(ref, torch.full((m,), Z), fronto, views, offsets, opts)[0]
    assert float(true.max()) < 0.02  # NCC > 0.98 everywhere on the true plane
    for d in (1.8, 1.9, 2.1, 2.25):
        wrong = view_costs(ref, torch.full((m,), d), fronto, views, offsets, opts)[0]
        assert float((wrong > true).float().mean()) > 0.97, d
    tilted = torch.nn.functional.normalize(torch.tensor([[0.5, 0.0, -1.0]]), dim=-1).repeat(m, 1)
    assert float((view_costs(ref, torch.full((m,), Z), tilted, views, offsets, opts)[0] > true).float().mean()) > 0.97
    # the multi-view aggregate with one view is that view's cost
    assert torch.allclose(aggregate(true[None], 2), true)


def test_geometric_term_is_zero_for_consistent_source_depth() -> None:
    images, ks, _ = _pair()
    opts = CostOptions()
    offsets = patch_offsets(opts, CPU)
    pix = _interior()
    ref = ref_patches(torch.tensor(images[0] / 255.0, dtype=torch.float32), pix, offsets, opts)
    m = len(pix)
    fronto = torch.tensor([[0.0, 0.0, -1.0]]).repeat(m, 1)
    photo = view_costs(ref, torch.full((m,), Z), fronto, _views(images, ks), offsets, opts)[0]
    good = _views(images, ks, torch.full((1, H, W), Z))
    geo = view_costs(ref, torch.full((m,), Z), fronto, good, offsets, opts, geometric=True)[0]
    assert torch.allclose(geo, photo, atol=1e-4)
    # source says 1.5 m: lifted and projected back, the pixel lands fx B / 1.5 - 8 = 2.67 px away
    bad = _views(images, ks, torch.full((1, H, W), 1.5))
    geo_bad = view_costs(ref, torch.full((m,), Z), fronto, bad, offsets, opts, geometric=True)[0]
    assert torch.allclose(geo_bad - photo, torch.full_like(photo, opts.geom_weight * (FX * B / 1.5 - SHIFT)), atol=1e-3)
    # 1 m: 8 px away, clamped at geom_max_error
    far = _views(images, ks, torch.full((1, H, W), 1.0))
    geo_far = view_costs(ref, torch.full((m,), Z), fronto, far, offsets, opts, geometric=True)[0]
    assert torch.allclose(geo_far - photo, torch.full_like(photo, opts.geom_weight * opts.geom_max_error), atol=1e-3)


def test_first_min_is_argmin() -> None:
    gen = torch.Generator().manual_seed(0)
    costs = torch.randint(0, 4, (4, 3, 500), generator=gen).float()  # many ties: the first lowest wins
    assert torch.equal(first_min(costs), costs.argmin(1, keepdim=True))
    costs = torch.rand(4, 5, 500, generator=gen)
    assert torch.equal(first_min(costs), costs.argmin(1, keepdim=True))


def test_transfer_depth_follows_the_plane() -> None:
    k_inv = torch.tensor(np.linalg.inv(_pair()[1][0]), dtype=torch.float32)
    ray_nb = torch.tensor([[10.0, 5.0, 1.0]]) @ k_inv.T
    ray = torch.tensor([[14.0, 5.0, 1.0]]) @ k_inv.T
    tilted = torch.nn.functional.normalize(torch.tensor([[0.3, 0.0, -1.0]]), dim=-1)
    d = transfer_depth(torch.tensor([2.0]), tilted, ray_nb, ray)
    x_nb = 2.0 * ray_nb
    x = d[:, None] * ray
    assert float(((x - x_nb) * tilted).sum()) == pytest.approx(0.0, abs=1e-5)  # same plane
    assert float(transfer_depth(torch.tensor([2.0]), torch.tensor([[0.0, 0.0, -1.0]]), ray_nb, ray)) == pytest.approx(
        2.0
    )


def test_propagation_spreads_a_correct_seed() -> None:
    images, ks, _ = _pair()
    opts = CostOptions()
    offsets = patch_offsets(opts, CPU)
    gray = torch.tensor(images[0] / 255.0, dtype=torch.float32)
    colours = checkerboard(H, W, CPU)
    views = _views(images, ks)
    patches = [ref_patches(gray, c, offsets, opts) for c in colours]
    gen = torch.Generator().manual_seed(0)
    n = H * W
    depth = torch.full((n,), 3.5)  # wrong everywhere ...
    normal = torch.tensor([[0.0, 0.0, -1.0]]).repeat(n, 1)
    seed = (H // 2) * W + W // 2
    depth[seed] = Z  # ... except one seed pixel
    k_inv = torch.tensor(np.linalg.inv(ks[0]), dtype=torch.float32)
    y, x = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    rays = torch.stack([x.reshape(-1), y.reshape(-1), torch.ones(n, dtype=torch.long)], -1).float() @ k_inv.T

    def cost_fn(ci: int, d: torch.Tensor, nrm: torch.Tensor) -> torch.Tensor:
        return view_costs(patches[ci], d, nrm, views, offsets, opts)[0]

    cost = torch.empty(n)
    for ci, c in enumerate(colours):
        cost[c] = cost_fn(ci, depth[c], normal[c])
    # no refinement: only propagation can fix pixels (perturbations 0, random planes out of range)
    prop = PropagationOptions(iterations=6, depth_perturbation=0.0, normal_perturbation=0.0)
    patchmatch_sweeps(depth, normal, cost, rays, (H, W), colours, cost_fn, (1.9, 3.6), prop, gen)
    inner = _interior()
    right = (depth[inner] - Z).abs() < 0.02
    assert float(right.float().mean()) > 0.9


def test_run_patchmatch_recovers_the_plane() -> None:
    images, ks, cams = _pair()
    vo = ViewOptions()
    sources = select_sources_cameras(cams, vo)
    assert sources == [[1], [0]]
    ranges = depth_ranges_cameras(cams, sources, vo)
    assert ranges[0][0] < Z < ranges[0][1]
    opts = PatchMatchOptions(levels=1, fine_iterations=4, geom_passes=1)
    res = run_patchmatch(images, ks, cams, sources, ranges, opts=opts)
    inner = _interior().numpy()
    d0 = res.depths[0].reshape(-1)[inner]
    assert float(np.mean(np.abs(d0 - Z) < 0.01 * Z)) > 0.9
    assert float(np.median(res.normals[0].reshape(-1, 3)[inner][:, 2])) < -0.99
    # frame 1 sees the plane too (its valid region is on the left)
    y, x = np.mgrid[0:H, 0:W]
    left = (x >= 5) & (x < W - SHIFT - 5) & (y >= 5) & (y < H - 5)
    assert float(np.mean(np.abs(res.depths[1][left] - Z) < 0.01 * Z)) > 0.9


@pytest.fixture
def one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_cost_chunks_on_several_threads_give_the_same_bits(one_torch_thread) -> None:
    images, ks, cams = _pair()
    vo = ViewOptions()
    sources = select_sources_cameras(cams, vo)
    ranges = depth_ranges_cameras(cams, sources, vo)
    # 256-pixel chunks: each colour of the 40 x 56 frames is 5 chunks, so 3 threads share every evaluation
    opts = PatchMatchOptions(levels=2, fine_iterations=2, geom_passes=1, chunk_pixels=256)
    one = run_patchmatch(images, ks, cams, sources, ranges, opts=opts)
    three = run_patchmatch(images, ks, cams, sources, ranges, opts=replace(opts, workers=3))
    for name in ("depths", "normals", "costs"):
        assert np.array_equal(getattr(one, name), getattr(three, name)), name
    inner = _interior().numpy()
    assert float(np.mean(np.abs(three.depths[0].reshape(-1)[inner] - Z) < 0.01 * Z)) > 0.9


def test_masked_pixels_get_no_depth() -> None:
    images, ks, cams = _pair()
    masks = np.zeros((2, H, W), dtype=bool)
    masks[0, 10:20, 20:30] = True
    vo = ViewOptions()
    sources = select_sources_cameras(cams, vo)
    res = run_patchmatch(
        images,
        ks,
        cams,
        sources,
        depth_ranges_cameras(cams, sources, vo),
        masks,
        PatchMatchOptions(levels=1, fine_iterations=4, geom_passes=0),
    )
    assert not res.depths[0][masks[0]].any()
    inner = np.zeros((H, W), dtype=bool)
    inner.reshape(-1)[_interior().numpy()] = True
    assert (res.depths[0][inner & ~masks[0]] > 0).mean() > 0.8


def test_camera_view_selection_prefers_overlapping_baselines() -> None:
    cams = np.zeros((5, 3, 4))
    cams[:, :, :3] = np.eye(3)
    cams[:, 0, 3] = -np.array([0.0, 0.1, 0.2, 0.3, 5.0])
    yaw = np.radians(80)  # frame 4 also looks sideways: excluded
    cams[4, :, :3] = np.array([[np.cos(yaw), 0, -np.sin(yaw)], [0, 1, 0], [np.sin(yaw), 0, np.cos(yaw)]])
    src = select_sources_cameras(cams, ViewOptions(num_sources=2))
    assert src[0] == [3, 2]
    assert 4 not in src[1]

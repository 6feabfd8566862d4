"""Our PatchMatch on CUDA beside COLMAP's (pycolmap-cuda12) on the same frames: seconds per frame and raw depth
accuracy (δ<1.25 and AbsRel over the pixels each gives a depth, after one per-clip median scale; valid share).

Both run as the mvs stage does (``MVSStage.process``, backends ``patchmatch`` and ``colmap``) on an sfm folder
made from the case's ground truth: ``scene/`` with its cameras and frames, and ``sparse/``, a COLMAP model of
the same cameras whose 3D points are back-projected from GT depth (:func:`sparse_from_depth`), so view
selection and depth ranges come from points as after a real sfm. Cases: ``icl`` (ICL-NUIM living room, the
first ``--frames`` frames, 640x480), ``middlebury`` (the motorcycle pair, 741x500), ``static-orbit``
(synthetic, ``--frames`` frames at 320x240); ``--size WxH`` resizes any of them.

    python benchmarks/cuda_mvs.py [--case icl] [--frames 8] [--size WxH] [--mvs JSON] [--json]

On a machine without CUDA it says so and exits with status 2; ``--device cpu`` runs ours on the CPU (and
COLMAP's row says why it cannot run) for checking the script.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotate.evaluation import evaluate_scene  # noqa: E402
from annotate.gt import ReaderOptions, read_gt  # noqa: E402
from annotate.synth.clip import render_preset  # noqa: E402
from stages.base import ClipInput, StageContext, StageError, Status  # noqa: E402
from stages.common.geometry import scale_intrinsics  # noqa: E402
from stages.common.layout import Scene, read_scene, write_scene  # noqa: E402
from stages.mvs.stage import MVSStage  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
CASES = ("icl", "middlebury", "static-orbit")
#: a GT point is seen by a frame when that frame's GT depth there agrees within this share (occlusion test)
VISIBLE_DEPTH_TOLERANCE = 0.01


def load_case(case: str, frames: int, size: tuple[int, int] | None = None) -> Scene:
    """The case's GT scene (frames, cameras, z-depth; 0 = no GT), resized to ``size`` (W, H) when given."""
    if case == "icl":
        gt = read_gt(DATA / "icl_nuim_livingroom1_clean_open3d", options=ReaderOptions(max_frames=frames))
    elif case == "middlebury":
        gt = read_gt(DATA / "middlebury2014_motorcycle_stereo")
    elif case == "static-orbit":
        gt = render_preset(case, seed=0, n_frames=frames).to_scene()
    else:
        raise SystemExit(f"unknown case {case!r}: one of {', '.join(CASES)}")
    assert gt.images is not None and gt.depths is not None
    depths = np.nan_to_num(gt.depths, nan=0.0).astype(np.float32)
    if size is None:
        return dataclasses.replace(gt, depths=depths)
    h0, w0 = gt.images[0].shape[:2]
    w, h = size
    return dataclasses.replace(
        gt,
        images=[cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in gt.images],
        depths=np.stack([cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST) for d in depths]),
        intrinsics=scale_intrinsics(gt.intrinsics, w / w0, h / h0),
        masks=None,
        dynamic_masks=None,
        image_sizes=None,
    )


def _project(scene: Scene, j: int, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 2) pixels (centres at integers) and (M,) z-depth of world points ``xyz`` (M, 3) in frame ``j``."""
    cam = xyz @ scene.cam_from_worlds[j][:, :3].T + scene.cam_from_worlds[j][:, 3]
    z = cam[:, 2]
    uv = cam @ scene.intrinsics[j].T
    return uv[:, :2] / np.where(np.abs(uv[:, 2:]) > 1e-12, uv[:, 2:], 1e-12), z


def sparse_from_depth(gt: Scene, out_dir: Path, per_frame: int = 300, seed: int = 0) -> int:
    """Write a COLMAP binary model of ``gt``'s cameras (PINHOLE, COLMAP's pixel centres at +0.5) into
    ``out_dir``, with ``per_frame`` 3D points back-projected from random GT-depth pixels of each frame; each
    point is observed by every frame that sees it in front, inside the image, and at its own GT depth there
    (within :data:`VISIBLE_DEPTH_TOLERANCE`). Points seen by fewer than two frames are dropped. Returns the
    number of points."""
    import pycolmap

    assert gt.images is not None and gt.depths is not None
    rng = np.random.default_rng(seed)
    h, w = gt.images[0].shape[:2]
    rec = pycolmap.Reconstruction()
    xyz_all, seen_all = [], []
    for i in range(len(gt)):
        vv, uu = np.nonzero(gt.depths[i] > 0)
        if len(uu) == 0:
            continue
        pick = rng.choice(len(uu), size=min(per_frame, len(uu)), replace=False)
        u, v = uu[pick].astype(np.float64), vv[pick].astype(np.float64)
        z = gt.depths[i][vv[pick], uu[pick]].astype(np.float64)
        rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(gt.intrinsics[i]).T
        cam = rays * z[:, None]
        rt = gt.cam_from_worlds[i]
        xyz = (cam - rt[:, 3]) @ rt[:, :3]  # world = R^T (X_cam - t)
        seen = []
        for j in range(len(gt)):
            uv, zj = _project(gt, j, xyz)
            ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
            inside = (zj > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
            gz = np.zeros_like(zj)
            gz[inside] = gt.depths[j][vi[inside], ui[inside]]
            seen.append(inside & (gz > 0) & (np.abs(gz - zj) <= VISIBLE_DEPTH_TOLERANCE * zj))
        xyz_all.append(xyz)
        seen_all.append(np.stack(seen, 1))
    xyz = np.concatenate(xyz_all)
    seen = np.concatenate(seen_all)
    keep = seen.sum(1) >= 2
    xyz, seen = xyz[keep], seen[keep]
    for i in range(len(gt)):
        k = gt.intrinsics[i]
        cam = pycolmap.Camera(
            model="PINHOLE", width=w, height=h, params=[k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5]
        )
        cam.camera_id = i + 1
        rec.add_camera_with_trivial_rig(cam)
        uv, _ = _project(gt, i, xyz[seen[:, i]])
        image = pycolmap.Image(name=gt.image_names[i], keypoints=uv + 0.5, camera_id=i + 1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(np.asarray(gt.cam_from_worlds[i], np.float64)))
    index = np.cumsum(seen, 0) - 1  # per point and frame: its keypoint index in that frame
    for p in range(len(xyz)):
        track = pycolmap.Track()
        for i in np.flatnonzero(seen[p]):
            track.add_element(int(i) + 1, int(index[p, i]))
        rec.add_point3D(xyz[p], track, np.zeros(3, np.uint8))
    out_dir.mkdir(parents=True, exist_ok=True)
    rec.write_binary(str(out_dir))
    return len(xyz)


def sfm_folder(gt: Scene, root: Path) -> Path:
    """An sfm artifact folder for ``gt``: ``scene/`` (frames and cameras, no depth) and ``sparse/``."""
    inp = Scene(gt.image_names, gt.cam_from_worlds, gt.intrinsics, images=gt.images, sources=gt.sources)
    write_scene(root / "sfm" / "scene", inp)
    sparse_from_depth(gt, root / "sfm" / "sparse")
    return root / "sfm"


def run_backend(cfg: MVSStage.Config, sfm: Path, gt: Scene, work: Path) -> dict:
    """One backend through ``MVSStage.process``: seconds per frame and raw-depth scores, or why it failed."""
    work.mkdir()
    t0 = time.perf_counter()
    try:
        res = MVSStage(cfg).process(ClipInput("case", "case"), {}, StageContext(work, work, {"sfm": sfm}))
    except StageError as exc:
        return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0]}"}
    seconds = (time.perf_counter() - t0) / len(gt)
    if res.status != Status.OK:
        return {"error": f"rejected: {res.reason}", "seconds_per_frame": seconds}
    pred = read_scene(work / "scene", load_images=False)
    assert pred.depths is not None
    m = evaluate_scene(dataclasses.replace(pred, masks=pred.depths > 0), gt)
    return {
        "seconds_per_frame": seconds,
        "device": res.columns.get("device"),
        "delta125": m.delta125,
        "absrel": m.absrel,
        "valid_fraction": m.valid_fraction,
    }


def warm_up(device: str) -> None:
    """CUDA context and kernels, outside the timing."""
    if device.startswith("cuda"):
        import torch

        torch.zeros(1, device=device).sum().item()


def _cell(value: float | None, fmt: str) -> str:
    return "–" if value is None else format(value, fmt)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", default="icl", choices=CASES)
    ap.add_argument("--frames", type=int, default=8, help="frames (icl, static-orbit; default 8)")
    ap.add_argument("--size", help="resize frames to WxH")
    ap.add_argument("--device", default="cuda", help="our PatchMatch's torch device (default cuda)")
    ap.add_argument("--threads", type=int, default=1, help="our PatchMatch's CPU threads with --device cpu")
    ap.add_argument("--mvs", default="{}", help="JSON settings of our PatchMatch (mvs stage config)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("no CUDA device here; --device cpu runs our PatchMatch on the CPU", file=sys.stderr)
        return 2
    size = tuple(int(x) for x in args.size.split("x")) if args.size else None
    gt = load_case(args.case, args.frames, size)  # type: ignore[arg-type]
    ours = MVSStage.Config.from_dict({**json.loads(args.mvs), "device": args.device, "threads": args.threads})
    colmap = MVSStage.Config(backend="colmap")
    rows = {}
    with tempfile.TemporaryDirectory(prefix="cuda-mvs-") as tmp:
        root = Path(tmp)
        sfm = sfm_folder(gt, root)
        warm_up(args.device)
        rows["ours (patchmatch)"] = run_backend(ours, sfm, gt, root / "ours")
        rows["COLMAP (pycolmap)"] = run_backend(colmap, sfm, gt, root / "colmap")
    h, w = gt.images[0].shape[:2]  # type: ignore[index]
    if args.json:
        print(json.dumps({"case": args.case, "frames": len(gt), "size": [w, h], "rows": rows}))
        return 0
    print(f"case {args.case}: {len(gt)} frames at {w}x{h}, device {args.device}, torch {torch.__version__}")
    print("| backend | s/frame | δ<1.25 % | AbsRel | valid |\n|---|---|---|---|---|")
    for name, r in rows.items():
        if "error" in r:
            print(f"| {name} | – | – | – | {r['error']} |")
            continue
        cells = [_cell(r[k], f) for k, f in (("delta125", ".2f"), ("absrel", ".4f"), ("valid_fraction", ".3f"))]
        print(f"| {name} | {r['seconds_per_frame']:.2f} | {' | '.join(cells)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

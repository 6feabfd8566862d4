"""matches + sfm against pycolmap's own default pipeline and the COLMAP command line, on the same frames.

For each clip ingest runs once (defaults); then, on its frames: ``ours`` (the matches and sfm stages, default
configs, seconds from their manifest rows); ``pycolmap`` (CPU SIFT extraction with one camera, sequential or
exhaustive matching, then the incremental and the global mapper; seconds include extraction and matching);
``colmap`` (Debian's `colmap` CLI: feature_extractor, sequential/exhaustive_matcher, mapper; skipped with a
note when it is not on PATH). A calibration that came with the input (KITTI's calib.txt) goes to both
baselines too, as a PINHOLE camera held fixed. Scores: camera AUC@3 / AUC@30 over all pairs of the sampled
frames (unregistered frames count as failures) and ``f``, the median focal-length error of the registered
frames, percent. ``--scaling`` times the matches stage alone on one synthetic clip at 50, 100 and 200 frames.

Usage: python benchmarks/bench_sfm.py [--clips NAME,...] [--scaling] [--skip-baselines] [--json] [--set KEY=VALUE]
[--doc PATH [--section NAME]]. ``--doc``: the clips' table goes into section NAME (default ``sfm-baselines``)
of PATH, the ``--scaling`` table into ``sfm-scaling``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from annotate import benchdoc  # noqa: E402

REAL = {
    "strecha_fountain_p11": ("images", {}),
    "middlebury_mvs_temple_sparse_ring": ("images", {"sfm": {"min_fov_deg": 20.0}}),
    "kitti_odometry_seq_a": ("image_l", {}),
    "instant_ngp_fox": ("images", {}),
    # 100 frames of a slow indoor walk (ingest keeps 64 at 640x480): long, dense tracks, our slowest case
    "icl_nuim_livingroom1_clean_open3d": ("image", {}),
}
SYNTH = ("static-orbit", "static-forward", "static-wide", "dynamic-people")
#: photo collections without GT (photos of several sizes: one camera per photo everywhere); scored by the
#: registered share only. The telephoto photos fail the paper's 30 deg FoV bound, so it is lowered.
COLLECTIONS = {"multiview_sacre_coeur_hloc": ("mapping", {"sfm": {"min_fov_deg": 15.0}})}
#: the clip set ``--clips`` runs by default, and what the name ``default`` stands for in it
DEFAULT_CLIPS = (*SYNTH, *REAL, *COLLECTIONS)


def shared_data() -> Path:
    return Path(os.environ.get("ANNOTATE_SHARED_DATA", REPO.parent / "shared" / "data"))


def run_stages(workdir: Path, source: Path, stages: str, configs: dict) -> dict:
    from annotate.inputs import parse_list
    from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
    from annotate.runner.driver import Driver
    from manifests.parquet_io import read_latest

    lst = workdir.parent / f"{workdir.name}.txt"
    lst.write_text(f"{source}\n")
    pipeline = configured_pipeline(RunConfig(stages=configs))
    Driver(pipeline, select(stages, pipeline), workdir, make_executor("local", 0), progress=False).run(parse_list(lst))
    return {s: read_latest(workdir, s).to_pylist()[-1] for s in stages.split(",")}


def score_rec(rec, frames: list[dict], gt) -> tuple[float, float, float, float]:
    """AUC@3, AUC@30, registered fraction and focal-length error (%, median over the registered frames) of
    a pycolmap reconstruction (None = nothing); without ``gt``, AUCs and focal error are NaN."""
    from annotate.evaluation import evaluate_scene

    nan = float("nan")
    if gt is None:
        return nan, nan, (rec.num_reg_images() / len(frames) if rec is not None else 0.0), nan
    from stages.common.layout import Scene

    by_name = {f["name"]: f["source"] for f in frames}
    names, poses, ks, sizes = [], [], [], []
    if rec is not None:
        for iid in rec.reg_image_ids():
            im = rec.images[iid]
            cam = rec.cameras[im.camera_id]
            names.append(im.name)
            poses.append(np.asarray(im.cam_from_world().matrix()))
            ks.append(np.asarray(cam.calibration_matrix()))  # focal lengths only are compared
            sizes.append((cam.width, cam.height))
    pred = (
        Scene(
            names,
            np.array(poses).reshape(-1, 3, 4),
            np.array(ks).reshape(-1, 3, 3),
            sources=[by_name[n] for n in names],
            image_sizes=sizes,
        )
        if names
        else None
    )
    m = evaluate_scene(pred, gt, universe=[f["source"] for f in frames])
    focal = nan if m.focal_error_pct is None else m.focal_error_pct
    return m.auc3 or 0.0, m.auc30 or 0.0, m.registered_fraction or 0.0, focal


def largest(models) -> object | None:
    recs = sorted(models.values(), key=lambda r: -r.num_reg_images()) if models else []
    return recs[0] if recs else None


def _colmap_params(k) -> str:
    """PINHOLE fx,fy,cx,cy in COLMAP's convention (pixel centres at +0.5) of a (3, 3) K in ours."""
    return ",".join(str(float(v)) for v in (k[0][0], k[1][1], k[0][2] + 0.5, k[1][2] + 0.5))


def pycolmap_baseline(
    frames_dir: Path, ordered: bool, tmp: Path, k=None, per_image: bool = False
) -> dict[str, tuple[float, object]]:
    """``k``: the input's calibration (our convention) when it came with one: a user would give it to
    pycolmap too (PINHOLE, held fixed in bundle adjustment). ``per_image``: one camera per image (a photo
    collection)."""
    import pycolmap

    db = tmp / "pyc.db"
    reader = pycolmap.ImageReaderOptions()
    if k is not None:
        reader.camera_model, reader.camera_params = "PINHOLE", _colmap_params(k)
    t = time.perf_counter()
    pycolmap.extract_features(
        db,
        frames_dir,
        camera_mode=pycolmap.CameraMode.PER_IMAGE if per_image else pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=pycolmap.FeatureExtractionOptions(),
    )
    if ordered:
        pycolmap.match_sequential(db)
    else:
        pycolmap.match_exhaustive(db)
    t_feat = time.perf_counter() - t
    inc, glo = pycolmap.IncrementalPipelineOptions(), pycolmap.GlobalPipelineOptions()
    if k is not None:
        inc.ba_refine_focal_length = inc.ba_refine_extra_params = inc.ba_refine_principal_point = False
        ba = glo.mapper.bundle_adjustment
        ba.refine_focal_length = ba.refine_extra_params = ba.refine_principal_point = False
    out = {}
    for kind, fn, opts in (
        ("incremental", pycolmap.incremental_mapping, inc),
        ("global", pycolmap.global_mapping, glo),
    ):
        d = tmp / f"pyc-{kind}"
        d.mkdir()
        t = time.perf_counter()
        rec = largest(fn(db, frames_dir, d, opts))
        out[kind] = (t_feat + time.perf_counter() - t, rec)
    return out


def colmap_cli(
    frames_dir: Path, ordered: bool, tmp: Path, k=None, per_image: bool = False
) -> tuple[float, object] | None:
    import pycolmap

    exe = shutil.which("colmap")
    if exe is None:
        return None
    db, sparse = tmp / "cli.db", tmp / "cli-sparse"
    sparse.mkdir()
    cmds = [
        [
            exe,
            "feature_extractor",
            "--database_path",
            str(db),
            "--image_path",
            str(frames_dir),
            "--ImageReader.single_camera",
            "0" if per_image else "1",
            "--SiftExtraction.use_gpu",
            "0",
            *(["--ImageReader.camera_model", "PINHOLE", "--ImageReader.camera_params", _colmap_params(k)] if k else []),
        ],
        [
            exe,
            "sequential_matcher" if ordered else "exhaustive_matcher",
            "--database_path",
            str(db),
            "--SiftMatching.use_gpu",
            "0",
        ],
        [
            exe,
            "mapper",
            "--database_path",
            str(db),
            "--image_path",
            str(frames_dir),
            "--output_path",
            str(sparse),
            *(["--Mapper.ba_refine_focal_length", "0", "--Mapper.ba_refine_extra_params", "0"] if k else []),
        ],
    ]
    t = time.perf_counter()
    from stages.common.colmap_logs import child_env

    # Debian's colmap 3.8 mapper still writes glog files despite GLOG_logtostderr (its Ceres INFO lines):
    # they go into this clip's temporary folder, not /tmp
    log_dir = tmp / "cli-glog"
    log_dir.mkdir()
    env = {**child_env(), "GLOG_log_dir": str(log_dir), "QT_QPA_PLATFORM": "offscreen"}
    for c in cmds:  # a mapper that finds no model exits non-zero: that is a result (nothing registered)
        done = subprocess.run(c, check=False, capture_output=True, env=env)
        if done.returncode != 0:
            break
    secs = time.perf_counter() - t
    models = [pycolmap.Reconstruction(str(d)) for d in sorted(sparse.iterdir()) if (d / "images.bin").exists()]
    models.sort(key=lambda r: -r.num_reg_images())
    return secs, (models[0] if models else None)


def bench_clip(name: str, source: Path, gt, configs: dict, tmp: Path, baselines: bool) -> dict:
    from stages.common.layout import read_scene

    w = tmp / f"w-{name}"
    run_stages(w, source, "ingest", configs)  # ingest first, so its time is not counted
    rows = run_stages(w, source, "ingest,matches,sfm", configs)
    ing = rows["ingest"]
    frames_dir = w / ing["artifact_dir"] / "frames"
    frames = json.loads((w / ing["artifact_dir"] / "frames.json").read_text())
    sfm = rows["sfm"]
    res = {"clip": name, "frames": len(frames)}
    secs = rows["matches"]["seconds"] + sfm["seconds"]
    focal = float("nan")
    if gt is None:
        a3 = a30 = float("nan")
        reg = (sfm["n_registered"] or 0) / len(frames)
    elif sfm["artifact_dir"] and (w / sfm["artifact_dir"] / "scene").exists():
        from annotate.evaluation import evaluate_scene

        m = evaluate_scene(
            read_scene(w / sfm["artifact_dir"] / "scene", load_images=False), gt, universe=[f["source"] for f in frames]
        )
        a3, a30, reg = m.auc3, m.auc30, m.registered_fraction
        focal = float("nan") if m.focal_error_pct is None else m.focal_error_pct
    else:
        a3 = a30 = reg = 0.0
    res["ours"] = {
        "seconds": secs,
        "auc3": a3,
        "auc30": a30,
        "registered": reg,
        "focal_err_pct": focal,
        "status": sfm["status"],
        "mapper": sfm["mapper"],
        "reason": sfm["reason"],
        "intrinsics": sfm["intrinsics_source"],
    }
    if baselines:
        ordered = rows["matches"]["ordered"]
        base = tmp / f"b-{name}"
        base.mkdir()
        # the input's calibration (KITTI's calib.txt) goes to the baselines too
        k = frames[0].get("intrinsics") if sfm["intrinsics_source"] == "input" else None
        res["baselines_calibrated"] = k is not None
        per_image = len({(f["width"], f["height"]) for f in frames}) > 1
        for kind, (s, rec) in pycolmap_baseline(frames_dir, ordered, base, k, per_image).items():
            a3, a30, reg, fe = score_rec(rec, frames, gt)
            res[f"pycolmap_{kind}"] = {"seconds": s, "auc3": a3, "auc30": a30, "registered": reg, "focal_err_pct": fe}
        cli = colmap_cli(frames_dir, ordered, base, k, per_image)
        if cli is None:
            res["colmap_cli"] = "skipped: `colmap` not on PATH (apt-get install -y colmap)"
        else:
            a3, a30, reg, fe = score_rec(cli[1], frames, gt)
            res["colmap_cli"] = {"seconds": cli[0], "auc3": a3, "auc30": a30, "registered": reg, "focal_err_pct": fe}
    return res


def scaling(tmp: Path) -> list[dict]:
    """matches stage alone on one synthetic clip (static-orbit rendered at 200 frames) at 50/100/200 frames."""
    from annotate.synth.writer import synth_clip

    root = tmp / "scaling"
    synth_clip(root, "static-orbit", seed=0, n_frames=200)
    out = []
    for n in (50, 100, 200):
        cfg = {"ingest": {"target_fps": None, "max_frames": n}}
        rows = run_stages(tmp / f"scale-{n}", root / "videos" / "static-orbit.mp4", "ingest,matches", cfg)
        m = rows["matches"]
        out.append(
            {
                "frames": m["n_frames"],
                "pairs": m["pairs"],
                "seconds": m["seconds"],
                "seconds_per_frame": m["seconds"] / m["n_frames"],
            }
        )
    return out


def parse_overrides(items: list[str]) -> dict[str, dict]:
    """``STAGE.KEY=VALUE`` items (VALUE as JSON, else a string) as {stage: {key: value}}."""
    out: dict[str, dict] = {}
    for item in items:
        key, _, value = item.partition("=")
        stage, _, field = key.partition(".")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        out.setdefault(stage, {})[field] = parsed
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--clips",
        default="default",
        help="synthetic presets (rendered into a temp dir; static-orbit@200 renders 200 frames and keeps every one; "
        "static-orbit~2 renders seed 2 instead of 0) or shared-data cases; the Sacre-Coeur photo collection (no GT: "
        "registered share only, AUC printed as nan) runs with one camera per photo in every column; "
        f"'default' stands for {','.join(DEFAULT_CLIPS)}",
    )
    ap.add_argument("--scaling", action="store_true")
    ap.add_argument("--skip-baselines", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--keep", type=Path, default=None, help="work in this directory and keep it (default: a temp dir)")
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.KEY=JSON", help="override one of our settings")
    benchdoc.add_argument(ap)
    ap.add_argument("--section", default="sfm-baselines", help="the section of --doc the clips' table goes into")
    args = ap.parse_args(argv)
    info = benchdoc.capture(None if argv is None else benchdoc.command_line([sys.argv[0], *argv]), args.doc)
    from stages.common.colmap_logs import route_colmap_logs

    route_colmap_logs()  # the pycolmap baselines log here: errors only, no glog files under /tmp
    overrides = parse_overrides(args.set)
    from annotate.gt import ReaderOptions, read_gt
    from annotate.synth.writer import synth_clip
    from stages.common.layout import read_scene

    results: dict[str, object] = {"clips": []}
    with tempfile.TemporaryDirectory(prefix="bench-sfm-") as t:
        tmp = Path(t) if args.keep is None else args.keep
        tmp.mkdir(parents=True, exist_ok=True)
        names = [n for c in args.clips.split(",") if c for n in (DEFAULT_CLIPS if c == "default" else (c,))]
        for name in names:
            if name in COLLECTIONS:
                folder, cfg = COLLECTIONS[name]
                src, gt = shared_data() / name / folder, None
            elif name in REAL:
                folder, cfg = REAL[name]
                src, gt = (
                    shared_data() / name / folder,
                    read_gt(shared_data() / name, options=ReaderOptions(load_images=False)),
                )
            else:  # a preset; PRESET@N: rendered at N frames, every one of them kept; PRESET~S: seed S
                rest, _, seed = name.partition("~")
                preset, _, count = rest.partition("@")
                n = int(count) if count else None
                paths = synth_clip(tmp / f"synth-{n or 'default'}-{seed or 0}", preset, seed=int(seed or 0), n_frames=n)
                src, cfg = paths.video, ({"ingest": {"target_fps": None, "max_frames": n}} if n else {})
                gt = read_scene(paths.gt, load_images=False, load_depths=False)
            cfg = {k: {**cfg.get(k, {}), **overrides.get(k, {})} for k in {*cfg, *overrides}}
            r = bench_clip(name, src, gt, cfg, tmp, not args.skip_baselines)
            results["clips"].append(r)
            if not args.json:
                print(format_row(r), flush=True)
        if args.scaling:
            results["scaling"] = scaling(tmp)
            if not args.json:
                for s in results["scaling"]:
                    print(
                        f"scaling: {s['frames']:4d} frames {s['pairs']:5d} pairs {s['seconds']:7.1f} s "
                        f"({s['seconds_per_frame']:.2f} s/frame)"
                    )
    if args.json:
        print(json.dumps(results, indent=1, default=str))
    if results["clips"]:
        benchdoc.write(args.doc, args.section, info, CLIPS_NOTE, clips_table(results["clips"]))
    if args.scaling:
        rows = [(s["frames"], f"{s['pairs']:,}", f"{s['seconds']:.1f}", f"{s['seconds_per_frame']:.2f}")
                for s in results["scaling"]]  # fmt: skip
        benchdoc.write(args.doc, "sfm-scaling", info, SCALING_NOTE,
                       benchdoc.table(("frames", "pairs", "seconds", "seconds a frame"), rows))  # fmt: skip
    return 0


CLIPS_NOTE = (
    "Cells: seconds (ours: matches + sfm; the baselines: extraction, matching and mapping), AUC@3 / AUC@30, `f`, "
    "and the share of frames registered where it is below 1; without GT, the frames registered."
)
SCALING_NOTE = "The matches stage alone on 50 / 100 / 200 frames of one `static-orbit` render."


def _cell(v: object, frames: int) -> str:
    """One column of a clip's result as the table's cell."""
    if not isinstance(v, dict):
        return "not run (no `colmap` on PATH)" if v is not None else "–"
    if v["auc3"] != v["auc3"]:  # nan: no GT, the frames registered only
        return f"{v['seconds']:.1f} s, {round(v['registered'] * frames)} of {frames} registered"
    out = f"{v['seconds']:.1f} s, {v['auc3']:.1f} / {v['auc30']:.1f}"
    if v["focal_err_pct"] == v["focal_err_pct"]:
        out += f", f {v['focal_err_pct']:.2f} %"
    return out + (f" ({100 * v['registered']:.0f} % reg.)" if v["registered"] < 1 else "")


def clips_table(clips: list[dict]) -> str:
    header = ("clip", "frames", "ours", "our verdict", "pycolmap incremental", "pycolmap global", "COLMAP CLI")
    rows = []
    for r in clips:
        ours = r["ours"]
        verdict = (
            f"{ours['status']} ({ours['mapper']})"
            if ours["status"] == "ok"
            else f"**{ours['status']}** ({ours['reason']})"
        )
        name = f"`{r['clip']}`" + (
            " (input calibration, given to the baselines too)" if r.get("baselines_calibrated") else ""
        )
        cells = [
            _cell(r.get(k), r["frames"]) for k in ("ours", "pycolmap_incremental", "pycolmap_global", "colmap_cli")
        ]
        rows.append((name, r["frames"], cells[0], verdict, *cells[1:]))
    return benchdoc.table(header, rows)


def format_row(r: dict) -> str:
    parts = [f"{r['clip']:34s} {r['frames']:3d} fr"]
    ours = r["ours"]
    for key in ("ours", "pycolmap_incremental", "pycolmap_global", "colmap_cli"):
        v = r.get(key)
        if isinstance(v, dict):
            ratio = "" if key == "ours" else f" x{v['seconds'] / max(ours['seconds'], 1e-9):.2f}"
            parts.append(
                f"{key}: {v['seconds']:6.1f}s{ratio} auc3 {v['auc3']:5.1f} auc30 {v['auc30']:5.1f}"
                f" reg {v['registered']:.2f} f {v['focal_err_pct']:.2f}%"
            )
        elif v is not None:
            parts.append(f"{key}: {v}")
    cal = " (input calibration, baselines given it too)" if r.get("baselines_calibrated") else ""
    parts.append(f"[ours {ours['status']} {ours['mapper']} {ours['reason'] or ''}{cal}]")
    return " | ".join(parts)


if __name__ == "__main__":
    raise SystemExit(main())

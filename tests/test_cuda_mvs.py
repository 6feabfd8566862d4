"""benchmarks/cuda_mvs.py on the CPU: the sparse model it builds from GT depth, and a small run of the script
with ``--device cpu`` (ours scored against GT, COLMAP's row naming why it cannot run here)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from stages.mvs.views import ViewOptions, depth_ranges_sparse, read_sparse, select_sources_sparse

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "cuda_mvs.py"


def _module():
    spec = importlib.util.spec_from_file_location("cuda_mvs", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_sparse_model_from_gt_depth(tmp_path: Path) -> None:
    cm = _module()
    gt = cm.load_case("static-orbit", 5, (96, 72))
    assert gt.images[0].shape[:2] == (72, 96) and gt.depths.shape == (5, 72, 96)
    n = cm.sparse_from_depth(gt, tmp_path / "sparse", per_frame=200)
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse"))
    assert rec.num_points3D() == n > 300 and rec.num_reg_images() == 5
    # the points lie on the GT surface: each observation reprojects within a pixel (COLMAP's +0.5 centres)
    rec.update_point_3d_errors()
    assert rec.compute_mean_reprojection_error() < 1e-6
    sparse = read_sparse(tmp_path / "sparse", gt.image_names)
    assert sparse is not None
    for i in range(len(gt)):
        xyz = sparse.xyz[sparse.visible[i]]
        cam = xyz @ gt.cam_from_worlds[i][:, :3].T + gt.cam_from_worlds[i][:, 3]
        uv = cam @ gt.intrinsics[i].T
        u, v = np.round(uv[:, 0] / uv[:, 2]).astype(int), np.round(uv[:, 1] / uv[:, 2]).astype(int)
        gz = gt.depths[i][v, u]
        assert np.all(np.abs(gz - cam[:, 2]) <= cm.VISIBLE_DEPTH_TOLERANCE * cam[:, 2] + 1e-9)
    ranges = depth_ranges_sparse(gt.cam_from_worlds, gt.intrinsics, sparse, ViewOptions())
    gt_median = np.array([np.median(d[d > 0]) for d in gt.depths])
    assert np.all((ranges[:, 0] < gt_median) & (gt_median < ranges[:, 1]))
    assert all(len(s) >= 2 for s in select_sources_sparse(gt.cam_from_worlds, sparse, ViewOptions()))


@pytest.mark.slow
def test_script_on_the_cpu() -> None:
    mvs = json.dumps({"num_sources": 3, "fine_iterations": 2})
    args = ["--device", "cpu", "--case", "static-orbit", "--frames", "8", "--size", "96x72", "--mvs", mvs, "--json"]
    out = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["frames"] == 8 and result["size"] == [96, 72]
    ours = result["rows"]["ours (patchmatch)"]
    assert ours["device"] == "cpu" and ours["seconds_per_frame"] > 0
    assert ours["delta125"] > 97.0 and ours["absrel"] < 0.03 and ours["valid_fraction"] > 0.1
    colmap = result["rows"]["COLMAP (pycolmap)"]
    if not pycolmap.has_cuda:
        assert "pycolmap-cuda12" in colmap["error"]

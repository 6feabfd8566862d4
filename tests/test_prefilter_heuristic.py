"""The heuristic prefilter through the runner: the shared real videos and GT sequences, and the synthetic
suite, give the verdicts their READMEs / meta.json expect, with the deciding scores clear of their
thresholds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from annotate.inputs import parse_list
from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
from annotate.runner.driver import Driver
from annotate.synth.writer import synth_clip
from manifests.parquet_io import read_latest
from stages.prefilter.heuristic.parallax import (
    cell_balanced_median,
    matched_parallax_scores,
    parallax_scores,
)
from stages.prefilter.prompt import PROMPT, InvalidAnswer, parse_answer
from stages.prefilter.stage import Config, PrefilterStage

SHOT_STARTS = [0, 30, 76, 137, 187, 242]
SHARED = {
    "bikes": "video_shot_cuts_bikes/bikes.mp4",
    "bunny": "video_animation_big_buck_bunny/bigbuckbunny.mp4",
    "terminal": "video_screen_recording_terminal/tutorial.mp4",
    "people": "video_static_camera_people/one-by-one-person-detection.mp4",
    "lady": "video_dynamic_lady_running/lady-running.mp4",
    "kitti": "kitti_odometry_seq_a/image_l",
    "icl": "icl_nuim_livingroom1_clean_open3d/image",
    "fox": "instant_ngp_fox/images",
}
SYNTH = ("static-orbit", "static-forward", "rotation-only", "static-camera-dynamic", "shot-cut", "motion-blur",
         "overlay", "dynamic-people", "fast-pan", "occluder", "dissolve", "repetitive")  # fmt: skip
#: the reason code each synthetic preset's verdict must carry first
CODES = {"shot-cut": "prefilter.shot_cut", "dissolve": "prefilter.dissolve", "occluder": "prefilter.obstruction",
         "fast-pan": "prefilter.rotation_only", "rotation-only": "prefilter.rotation_only",
         "motion-blur": "prefilter.motion_blur", "overlay": "prefilter.overlay",
         "static-camera-dynamic": "prefilter.stationary", "static-orbit": "prefilter.accept",
         "repetitive": "prefilter.repetitive_texture"}  # fmt: skip


def run_prefilter(workdir: Path, sources: list[Path], config: dict | None = None) -> dict[str, dict]:
    lst = workdir.parent / f"{workdir.name}.txt"
    lst.write_text("".join(f"{s}\n" for s in sources))
    pipeline = configured_pipeline(RunConfig(stages={"prefilter": config or {}}))
    Driver(pipeline, select("ingest,prefilter", pipeline), workdir, make_executor("local", 0)).run(parse_list(lst))
    return {r["source"]: r for r in read_latest(workdir, "prefilter").to_pylist()}


@pytest.fixture(scope="session")
def synth_suite(tmp_path_factory) -> Path:
    out = tmp_path_factory.getbasetemp() / "synth_suite"
    for p in SYNTH:
        synth_clip(out, p)
    return out


def test_parse_answer_contract():
    assert (
        parse_answer(
            '{"classification": "ACCEPT", "reason": "Good candidate", "scene_dynamics": "Dynamic"}'
        ).scene_dynamics
        == "Dynamic"
    )
    with pytest.raises(InvalidAnswer):
        parse_answer('{"classification": "accept", "reason": "", "scene_dynamics": "Static"}')
    assert "STEP 2: CHECK FOR GEOMETRIC & TEXTURAL SUITABILITY" in PROMPT


def test_camera_motion_counts_each_image_cell_once():
    """300 static corners on a logo in one cell and 10 moving points in each of 12 other cells: the plain
    median says stationary, the cell-balanced one says the image moves by 5 px."""
    rng = np.random.default_rng(0)
    logo = rng.uniform([0, 0], [70, 50], (300, 2))  # inside cell (0, 0) of a 320 x 240 image
    cells = [(cx, cy) for cx in range(4) for cy in range(4) if (cx, cy) != (0, 0)][:12]
    scene = np.concatenate(
        [rng.uniform([80 * cx + 1, 60 * cy + 1], [80 * cx + 79, 60 * cy + 59], (10, 2)) for cx, cy in cells]
    )
    points = np.concatenate([logo, scene])
    moves = np.concatenate([np.zeros(len(logo)), np.full(len(scene), 5.0)])
    assert float(np.median(moves)) == 0.0
    assert cell_balanced_median(points, moves, (320, 240)) == pytest.approx(5.0)
    assert cell_balanced_median(logo, np.zeros(len(logo)), (320, 240)) == 0.0


def test_photos_klt_cannot_follow_are_matched_not_read_as_a_still_camera(shared_data):
    """Two tourist photos of one landmark, of different sizes: KLT follows nothing from one to the other.
    That must not count as a zero-motion pair (it read as "stationary camera, motion 0.0000" before); SIFT
    matches between the photos, each at its own size, measure the motion instead."""
    import cv2

    from stages.prefilter.frames import to_gray

    folder = shared_data / "multiview_sacre_coeur_hloc" / "mapping"
    a, b = (to_gray(cv2.cvtColor(cv2.imread(str(folder / n)), cv2.COLOR_BGR2RGB), 320)
            for n in ("60584745_2207571072.jpg", "51091044_3486849416.jpg"))  # fmt: skip
    assert a.shape != b.shape
    same = [a, cv2.resize(b, (a.shape[1], a.shape[0]))]  # what the tracker sees: one size
    assert parallax_scores(same, span=8, anchors=6).n_pairs == 0
    m = matched_parallax_scores([a, b], anchors=6)
    assert m.n_pairs == 1
    assert m.motion > 5 * Config().stationary_max_motion


def test_photos_nothing_matches_are_rejected_as_unmeasurable_not_as_a_still_camera(shared_data, tmp_path):
    """LightGlue's two Sacre-Coeur photos (a wide viewpoint change, two sizes): neither KLT nor SIFT at the
    pre-filter's resolution finds a verified pair, so the motion is unknown, and the reason says so."""
    folder = tmp_path / "pair"
    folder.mkdir()
    for name in ("sacre_coeur1.jpg", "sacre_coeur2.jpg"):
        (folder / name).symlink_to(shared_data / "image_pairs_lightglue_assets" / name)
    (row,) = run_prefilter(tmp_path / "w", [folder]).values()
    assert row["classification"] == "REJECT_SOFT" and row["parallax_pairs"] == 0
    assert "unmeasurable" in row["verdict_reason"] and "stationary" not in row["verdict_reason"]


@pytest.mark.slow
def test_shared_cases_get_their_expected_verdicts(shared_data, tmp_path):
    paths = {k: (shared_data / v).resolve() for k, v in SHARED.items()}
    rows = {
        k: r
        for k, p in paths.items()
        for s, r in run_prefilter(tmp_path / "w", list(paths.values())).items()
        if s == str(p)
    }
    cfg = Config()
    got = {k: (r["classification"], r["scene_dynamics"]) for k, r in rows.items()}
    bikes = rows["bikes"]
    assert bikes["classification"] == "REJECT_HARD" and bikes["status"] == "rejected"
    assert bikes["cut_frames"] == SHOT_STARTS[1:] and bikes["reason_code"] == "prefilter.shot_cut"
    assert bikes["cut_score_margin"] < 0.9  # every continuous pair at least 10 % below the cut bar
    assert got["terminal"][0] == "REJECT_HARD" and rows["terminal"]["flat_fraction"] > 1.5 * cfg.screen_min_flat
    assert got["people"] == ("REJECT_SOFT", "Dynamic")
    assert rows["people"]["camera_motion"] < 0.2 * cfg.stationary_max_motion
    assert got["lady"][0] != "REJECT_HARD" and got["lady"][1] == "Dynamic"
    assert rows["lady"]["overlay_fraction"] < 0.5 * cfg.overlay_max_fraction  # the small watermark is not "heavy"
    for k in ("kitti", "icl", "fox"):
        assert got[k][0] == "ACCEPT", (k, rows[k]["reason"])
        assert rows[k]["parallax"] > 2 * cfg.parallax_min, k
        assert rows[k]["repetitive_fraction"] < 0.7 * cfg.repetition_max_fraction, k  # icl: 0.36
    # known gap: a shaded-3D cartoon with a still camera reads as REJECT_SOFT (stationary), not REJECT_HARD
    assert got["bunny"][0] == "REJECT_SOFT" and rows["bunny"]["camera_motion"] < cfg.stationary_max_motion


@pytest.fixture(scope="module")
def suite_run(synth_suite, tmp_path_factory) -> tuple[Path, dict[str, dict]]:
    workdir = tmp_path_factory.mktemp("suite_prefilter") / "w"
    rows = run_prefilter(workdir, [synth_suite / "videos" / f"{p}.mp4" for p in SYNTH])
    return workdir, {Path(s).stem: r for s, r in rows.items()}


@pytest.mark.slow
def test_synthetic_suite_verdicts(synth_suite, suite_run):
    workdir, by = suite_run
    cfg = Config()
    for p in SYNTH:
        meta = json.loads((synth_suite / "gt" / p / "meta.json").read_text())
        assert by[p]["classification"] == meta["expected_verdict"], (p, by[p]["reason"])
    assert by["static-camera-dynamic"]["scene_dynamics"] == "Dynamic"
    assert {p: by[p]["reason_code"] for p in CODES} == CODES
    assert all(r["reason_code"] in PrefilterStage.reason_codes for r in by.values() if r["status"] != "ok")
    assert {r["schema_version"] for r in by.values()} == {3}
    assert by["shot-cut"]["cut_frames"] == [18]
    for p in ("fast-pan", "occluder", "dissolve"):  # continuous footage, or a gradual transition: no cut
        assert by[p]["cut_frames"] == [] and by[p]["n_cuts"] == 0, (p, by[p]["reason"])
    assert by["dissolve"]["n_dissolves"] == 1 and by["occluder"]["n_obstructions"] == 1
    assert by["fast-pan"]["blur_ratio"] > 1.2 * cfg.blur_max_ratio  # light blur: not "edges lost"
    assert by["motion-blur"]["blur_ratio"] < 0.85 * cfg.blur_max_ratio
    assert by["overlay"]["overlay_fraction"] > 1.5 * cfg.overlay_max_fraction
    # a sideways walk along a tiled wall: its top edge and tile rows keep their pixels, but run one way only
    assert by["repetitive"]["overlay_fraction"] < 0.5 * cfg.overlay_max_fraction
    assert by["repetitive"]["repetitive_fraction"] > 1.2 * cfg.repetition_max_fraction
    for p in ("static-orbit", "static-forward", "overlay", "dynamic-people"):
        assert by[p]["repetitive_fraction"] < 0.5 * cfg.repetition_max_fraction, p
    assert by["rotation-only"]["parallax"] < 0.7 * cfg.parallax_min
    assert by["static-camera-dynamic"]["camera_motion"] < 0.1 * cfg.stationary_max_motion
    for p in ("static-orbit", "static-forward"):
        assert by[p]["parallax"] > 1.5 * cfg.parallax_min and by[p]["scene_dynamics"] == "Static", p
    # rerun: nothing to do, same rows
    again = run_prefilter(workdir, [synth_suite / "videos" / f"{p}.mp4" for p in SYNTH])
    assert {Path(s).stem: r["started_at"] for s, r in again.items()} == {p: r["started_at"] for p, r in by.items()}


@pytest.mark.slow
def test_dynamic_people_reads_dynamic(suite_run):
    """The movers' moving share clears the Dynamic bar with a margin."""
    _, by = suite_run
    assert by["dynamic-people"]["scene_dynamics"] == "Dynamic"
    assert by["dynamic-people"]["moving_fraction"] > 1.5 * Config().dynamic_min_fraction


def test_thresholds_are_settings(tmp_path):
    with pytest.raises(ValueError):
        Config(n_frames=0)
    assert Config.from_dict({"parallax_min": "0.01"}).parallax_min == 0.01


def test_mixed_frame_sizes_get_a_verdict_not_an_error(shared_data, tmp_path):
    """An unordered photo collection (10 photos, 7 sizes, portrait and landscape): the measures run on
    frames brought to one size, and the clip gets a verdict row."""
    folder = shared_data / "multiview_sacre_coeur_hloc" / "mapping"
    (row,) = run_prefilter(tmp_path / "w", [folder]).values()
    assert row["status"] in ("ok", "rejected"), (row["error_type"], row["error"])
    assert row["classification"] in ("ACCEPT", "REJECT_SOFT", "REJECT_HARD")

"""``annotate report``: one static HTML page for a whole run.

    annotate report W --out report.html [--gt GT_DIR] [--max-clips N]

The funnel (clips in, rejected per stage and per reason code, accepted), every clip accepted or rejected
with thumbnails, where it stopped and why, its camera path from above and from the side, depth and
valid-mask previews, quality features and classifier votes, and its scores against ground truth when
there is GT: ``--gt``, or a ``gt/`` folder beside the workdir (the layout of ``annotate synth`` and
``make run``). Clips with quality features can be labelled good / bad on the page, and the labels copied
or downloaded as a CSV for ``annotate classifier train``. Images go to ``<page stem>_files/`` beside it.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the command imports its modules when it runs
    from annotate.visual.clips import ClipView
    from annotate.visual.report import Evaluation

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="a static HTML page of a whole run (funnel, every clip, GT scores)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("workdir", type=Path, nargs="?", metavar="W")
    p.add_argument("-w", "--workdir", dest="workdir_opt", type=Path, default=None, metavar="W", help="the workdir")
    p.add_argument("--out", type=Path, required=True, help="the page to write (e.g. report.html)")
    p.add_argument("--gt", type=Path, default=None, metavar="DIR", help="GT scenes (default: W/../gt when present)")
    p.add_argument("--max-clips", type=int, default=None, metavar="N", help="at most N clips, in source order")
    p.set_defaults(func=run)


def default_gt(workdir: Path) -> Path | None:
    """The ``gt/`` folder beside a workdir, when it holds scenes."""
    from annotate.evaluation.matching import discover_scenes

    gt = (workdir.parent if workdir.name else workdir.resolve().parent) / "gt"
    return gt if gt.is_dir() and discover_scenes(gt) else None


def make_report(
    workdir: Path, out: Path, gt_root: Path | None = None, max_clips: int | None = None, title: str | None = None
) -> tuple[Path, int]:
    """Write the report of ``workdir`` to ``out`` (scores against ``gt_root`` when given); returns the page
    and how many clips it shows."""
    from annotate.evaluation.workdir import evaluate_workdir, match_clips_to_gt
    from annotate.visual.clips import all_outcomes, iter_clips, stage_order
    from annotate.visual.report import Evaluation, render_report
    from classifiers.features import FEATURE_SCHEMA

    clips: Iterable[ClipView] = iter_clips(workdir, limit=max_clips)
    evaluation = None
    if gt_root is not None:
        evaluation = Evaluation(gt_root)
        evaluation.metrics = {o.clip_id: m for o, m in evaluate_workdir(workdir, gt_root)}
        clips = _with_cloud_scores(clips, match_clips_to_gt(all_outcomes(workdir), gt_root), evaluation)
    return render_report(
        clips,
        out,
        title=title or f"annotate run report: {workdir}",
        order=stage_order(workdir),
        feature_names=FEATURE_SCHEMA.names,
        evaluation=evaluation,
    )


def _with_cloud_scores(
    clips: Iterable[ClipView], gt_of: Mapping[str, Path], evaluation: Evaluation
) -> Iterator[ClipView]:
    """``clips``, scoring on the way each fused cloud against its clip's GT scene (when it has both)."""
    from annotate.evaluation.cloud import cloud_accuracy
    from stages.common.layout import read_scene

    for c in clips:
        gt_path = gt_of.get(c.clip_id)
        if c.fused_xyz is not None and len(c.fused_xyz) and c.scene is not None and gt_path is not None:
            gt = read_scene(gt_path, load_images=False)
            if gt.depths is not None:
                evaluation.cloud_within[c.clip_id] = cloud_accuracy(
                    c.fused_xyz, c.scene, gt, evaluation.cloud_tolerance
                ).within
        yield c


def run(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError

    workdir = args.workdir_opt or args.workdir
    if workdir is None:
        raise CLIError("give the workdir: annotate report W --out report.html (or -w W)")
    if not (workdir / "manifests").is_dir():
        raise CLIError(f"{workdir} is not an annotate workdir (no manifests/)")
    gt = args.gt if args.gt is not None else default_gt(workdir)
    if args.gt is not None and not args.gt.is_dir():
        raise CLIError(f"--gt {args.gt}: no such folder")
    page, n = make_report(workdir, args.out, gt, args.max_clips)
    print(f"{n} clips -> {page}" + (f" (scored against {gt})" if gt is not None else ""))
    return 0

"""``annotate eval``: score predicted scenes against GT scenes (camera AUC, focal-length error, depth
δ<1.25 / AbsRel).

``--pred DIR`` and ``--gt DIR`` each take one unified-layout scene or a folder of them; predictions are
paired with GT scenes by directory name (then by the source named in their meta). Camera scores, δ and
the focal-length error (median relative error, each side's focal length in units of its own image size)
are percentages, registered_fraction and valid_fraction are fractions (0..1), absrel is a ratio.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate predictions against ground truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--pred", type=Path, metavar="DIR", help="a predicted scene or a folder of them")
    src.add_argument("-w", "--workdir", type=Path, metavar="W", help="a pipeline work directory (all clips, yield)")
    p.add_argument("--gt", type=Path, required=True, metavar="DIR", help="a GT scene or a folder of them")
    p.add_argument("--clip", default=None, metavar="ID", help="only this clip (predicted scene dir name)")
    p.add_argument("--json", action="store_true", help="one JSON object per clip per line")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.evaluation import MatchError, discover_scenes, evaluate_scene, json_lines, match_scenes, table
    from stages.common.layout import LayoutError, read_scene

    if args.workdir is not None:
        return _run_workdir(args)
    try:
        preds = discover_scenes(args.pred)
        gts = discover_scenes(args.gt)
        if args.clip is not None:
            if args.clip not in preds:
                raise CLIError(f"no predicted scene named {args.clip!r} in {args.pred} (have: {', '.join(preds)})")
            preds = {args.clip: preds[args.clip]}
        pairs = match_scenes(preds, gts)
        if not pairs:
            raise CLIError(f"no predicted scene in {args.pred} matches a GT scene in {args.gt}")
        results = []
        for clip_id, pred_path, gt_path in pairs:
            pred = read_scene(pred_path, load_images=False)
            gt = read_scene(gt_path, load_images=False)
            results.append(evaluate_scene(pred, gt, clip_id=clip_id, accepted=True, stage="pred"))
    except (MatchError, LayoutError) as exc:
        raise CLIError(str(exc)) from exc
    print(json_lines(results) if args.json else table(results), end="")
    return 0


def _run_workdir(args: argparse.Namespace) -> int:
    """Every clip of a workdir: yield, where each stopped and why, and metrics where GT exists."""
    import dataclasses

    from annotate.cli import CLIError
    from annotate.evaluation import MatchError, json_lines, table
    from annotate.evaluation.workdir import evaluate_workdir, yield_summary
    from stages.common.layout import LayoutError
    from stages.export.layout_export import base_scene_name

    if not (args.workdir / "manifests").is_dir():
        raise CLIError(f"{args.workdir} is not an annotate workdir (no manifests/)")
    try:
        results = evaluate_workdir(args.workdir, args.gt, args.clip)
    except (MatchError, LayoutError) as exc:
        raise CLIError(str(exc)) from exc
    if not results:
        raise CLIError(f"no clip in {args.workdir}" + (f" matches {args.clip!r}" if args.clip else ""))
    if args.json:
        print(json_lines([m for _, m in results]), end="")
        return 0
    with_gt = [(o, m) for o, m in results if m.registered_fraction is not None or m.delta125 is not None]
    # The table (and its mean) covers accepted clips: those are the labels a trainer would get.
    labelled = [
        dataclasses.replace(m, clip_id=f"{o.clip_id[:8]} {base_scene_name(o.source)}"[:40])
        for o, m in with_gt
        if o.accepted
    ]
    if labelled:
        print(table(labelled), end="")
    y = yield_summary([o for o, _ in results])
    stopped = ", ".join(f"{s}: {n}" for s, n in y["stopped_at"].items()) or "none"
    print(f"yield: {y['accepted']} of {y['clips']} clips accepted; stopped at {stopped}")
    for o, _ in results:
        if not o.accepted:
            print(f"  {o.clip_id[:8]} {base_scene_name(o.source)}: {o.stage}: {o.reason}")
    missing = len(results) - len(with_gt)
    if missing:
        print(f"({missing} clip(s) without a matching GT scene or without predictions)")
    return 0

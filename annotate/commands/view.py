"""``annotate view``: a workdir's clips in the Rerun 3D viewer.

    annotate view W [CLIP ...] [--save FILE.rrd]
    annotate view -w W [CLIP ...] [--save FILE.rrd]

Per clip: the camera frusta with their frames, the sparse points, per frame the depth map and valid mask,
the fused point cloud, and where the clip stopped and why; a clip that stopped before sfm shows its
frames. CLIP is a clip id (or a prefix of one), a scene name or a source file stem; none: every clip.
``--save`` writes the recording without opening a window; open it later with ``rerun FILE.rrd``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="look at clips in 3D (Rerun viewer, or --save an .rrd recording)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("args", nargs="*", metavar="W [CLIP ...]", help="the workdir (unless -w), then clips")
    p.add_argument("-w", "--workdir", type=Path, default=None, help="the workdir")
    p.add_argument("--save", type=Path, metavar="FILE", help="write a Rerun recording (.rrd) instead of opening it")
    p.add_argument("--max-frames", type=int, default=8, metavar="N", help="frames shown of a clip without cameras")
    p.set_defaults(func=run)


def split_workdir(args: argparse.Namespace) -> tuple[Path, list[str]]:
    """(workdir, clip selectors) from ``-w W CLIP ...`` or ``W CLIP ...``."""
    from annotate.cli import CLIError

    rest = list(args.args)
    workdir = args.workdir
    if workdir is None:
        if not rest:
            raise CLIError("give the workdir: annotate view W [CLIP ...] (or -w W)")
        workdir = Path(rest.pop(0))
    if not (workdir / "manifests").is_dir():
        raise CLIError(f"{workdir} is not an annotate workdir (no manifests/)")
    return workdir, rest


def run(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.visual.clips import load_clips
    from annotate.visual.recording import build_recording

    workdir, wanted = split_workdir(args)
    if args.save is None and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise CLIError(
            "no display to open the viewer on: write a recording with --save FILE.rrd, then `rerun FILE.rrd`"
        )
    try:
        clips = load_clips(workdir, wanted, max_frames=args.max_frames)
    except KeyError as exc:
        raise CLIError(str(exc.args[0])) from exc
    if not clips:
        raise CLIError(f"{workdir} has no clips (no ingest rows)")
    if args.save is not None:
        args.save.parent.mkdir(parents=True, exist_ok=True)
    build_recording(clips, args.save)
    accepted = sum(c.accepted for c in clips)
    where = f"-> {args.save}" if args.save is not None else "-> the Rerun viewer"
    print(f"{len(clips)} clip(s), {accepted} accepted {where}")
    return 0

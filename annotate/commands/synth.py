"""``annotate synth``: render synthetic clips with exact ground truth (the built-in sample data).

``annotate synth OUT --preset NAME`` writes one clip; ``annotate synth OUT --suite`` writes every
preset plus OUT/videos.txt and OUT/frames.txt; ``annotate synth --list`` shows the presets.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)[xX](\d+)", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f"size must look like 320x240, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth",
        help="render synthetic clips with exact ground truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("out", type=Path, nargs="?", metavar="OUT", help="output folder")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--preset", metavar="NAME", help="render one preset (see --list)")
    what.add_argument("--suite", action="store_true", help="render every preset and write videos.txt / frames.txt")
    what.add_argument("--list", action="store_true", help="list the presets and exit")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default 0); same seed, same bytes")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="frames per clip (default: the preset's)")
    p.add_argument("--size", type=_size, default=(320, 240), metavar="WxH", help="frame size (default 320x240; even)")
    p.add_argument("--overwrite", action="store_true", help="re-render clips that are already complete")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.synth.presets import PRESET_NAMES, PRESETS

    if args.list:
        for name in PRESET_NAMES:
            pr = PRESETS[name]
            print(f"{name:22s} {pr.n_frames:3d} frames  {pr.verdict:<11s}  {pr.description}")
        return 0
    if args.out is None:
        raise CLIError("synth: OUT (the output folder) is required")
    width, height = args.size
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise CLIError(f"--size must be even and at least 16x16 (H.264 yuv420p), got {width}x{height}")
    names = list(PRESET_NAMES) if args.suite else [args.preset]
    if args.preset is not None and args.preset not in PRESETS:
        raise CLIError(f"unknown preset {args.preset!r}; known: {', '.join(PRESET_NAMES)}")
    if args.frames is not None:
        too_few = [n for n in names if args.frames < PRESETS[n].min_frames]
        if too_few:
            need = max(PRESETS[n].min_frames for n in too_few)
            raise CLIError(f"--frames {args.frames} is too few for {', '.join(too_few)} (needs at least {need})")

    from annotate.synth.writer import synth_clip, write_lists

    for name in names:
        paths = synth_clip(
            args.out, name, seed=args.seed, n_frames=args.frames, size=(width, height), overwrite=args.overwrite
        )
        state = f"{paths.seconds:.1f} s" if paths.rendered else "kept (already complete)"
        print(f"{paths.video}\t{paths.frames}\t{paths.gt}\t{state}")
    videos, frames = write_lists(args.out)
    print(f"{videos}\n{frames}")
    return 0

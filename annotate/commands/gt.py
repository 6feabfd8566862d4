"""``annotate gt``: convert ground-truth datasets to the unified layout (``convert``, ``detect``, ``formats``)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from annotate.gt.registry import FORMAT_NAMES

    p = subparsers.add_parser("gt", help="ground-truth datasets -> unified layout", description=__doc__)
    sub = p.add_subparsers(dest="gt_command", metavar="ACTION", required=True)

    c = sub.add_parser("convert", help="convert SRC (one case folder) into the scene directory OUT")
    c.add_argument("src", type=Path, metavar="SRC")
    c.add_argument("out", type=Path, metavar="OUT")
    c.add_argument(
        "--format",
        "-f",
        dest="fmt",
        default="auto",
        choices=(*FORMAT_NAMES, "auto"),
        help="source format (default: auto, detected from the files present)",
    )
    c.add_argument("--max-frames", type=int, default=None, help="keep the first N frames only")
    g = c.add_argument_group("open3d-log")
    for name, default in (("fx", 525.0), ("fy", 525.0), ("cx", 319.5), ("cy", 239.5)):
        g.add_argument(
            f"--{name}",
            type=float,
            default=None,
            help=f"intrinsics in pixels (all four or none; default: camera_intrinsic.json or {default})",
        )
    g.add_argument("--depth-scale", type=float, default=1000.0, help="depth PNG units per metre (default 1000)")
    g.add_argument("--trajectory", default=None, help=".log file, relative to SRC (default: the one matching)")
    c.add_argument(
        "--strecha-source",
        choices=("auto", "json", "camera"),
        default="auto",
        help="strecha: gt/cameras.json or the original .camera files (default: json if present)",
    )
    c.add_argument("--image-dir", default=None, help="colmap: image folder (default: searched beside the model)")
    c.set_defaults(func=_convert)

    d = sub.add_parser("detect", help="print the format detected in SRC")
    d.add_argument("src", type=Path, metavar="SRC")
    d.set_defaults(func=_detect)

    f = sub.add_parser("formats", help="list the formats")
    f.set_defaults(func=_formats)


def _convert(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.gt import GTError, ReaderOptions, convert
    from stages.common.layout import LayoutError

    try:
        options = ReaderOptions(
            max_frames=args.max_frames,
            fx=args.fx,
            fy=args.fy,
            cx=args.cx,
            cy=args.cy,
            depth_scale=args.depth_scale,
            trajectory=args.trajectory,
            strecha_source=args.strecha_source,
            image_dir=args.image_dir,
        )
        result = convert(args.src, args.out, args.fmt, options)
    except (GTError, LayoutError) as exc:
        raise CLIError(str(exc)) from exc
    print(f"{result.out}\t{result.format}\t{result.n_frames} frames\t{'depth' if result.has_depth else 'no depth'}")
    return 0


def _detect(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.gt import GTError, detect_format

    try:
        print(detect_format(args.src))
    except GTError as exc:
        raise CLIError(str(exc)) from exc
    return 0


def _formats(args: argparse.Namespace) -> int:
    from annotate.gt import FORMAT_NAMES, READERS

    for name in FORMAT_NAMES:
        print(f"{name:18s} {READERS[name].description}")
    return 0

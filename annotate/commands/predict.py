"""``annotate predict CHECKPOINT INPUTS... --out DIR``: run a VGGT-Ω checkpoint on videos or image folders.

CHECKPOINT is a checkpoint folder of ``annotate train``, its ``model.safetensors``, or a released VGGT-Ω
``.pt``. INPUTS are videos or image folders (or a ``videos.txt`` list). Each input becomes a scene of the
unified layout under DIR, so ``annotate eval --pred DIR --gt GT`` scores the model.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "predict", help="run a VGGT-Ω checkpoint on videos or image folders", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("checkpoint", type=Path)
    p.add_argument("inputs", nargs="+", type=Path, help="videos, image folders, or a .txt list of them")
    p.add_argument("--out", required=True, type=Path, metavar="DIR")
    p.add_argument("--pixel-area", type=int, default=512 * 512, help="model input H*W per frame")
    p.add_argument("--max-frames", type=int, default=24, help="frames per input, evenly spaced")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.inputs import InputListError, parse_list
    from annotate.trainer.model.checkpoint import CheckpointError
    from annotate.trainer.predict import PredictConfig, predict
    from stages.base import StageError

    sources: list[Path] = []
    try:
        for item in args.inputs:
            if item.suffix == ".txt" and item.is_file():
                sources += [Path(c.source) for c in parse_list(item)]
            else:
                sources.append(item)
        cfg = PredictConfig(pixel_area=args.pixel_area, max_frames=args.max_frames, device=args.device)
        for path in predict(args.checkpoint, sources, args.out, cfg):
            print(path)
    except (InputListError, CheckpointError, StageError, ValueError, FileNotFoundError) as exc:
        raise CLIError(str(exc)) from exc
    return 0

"""Our models against the upstream parity fixtures, then VGGT-Ω costs on the meta device (nothing allocated):
parameters per preset, aggregator FLOPs of register attention against global attention, and
training-activation bytes against a VGGT-style variant.

    python benchmarks/bench_model.py [--frames 24] [--size 512] [--doc PATH]

Prints Markdown tables; ``--doc`` writes them into sections ``model-parity`` and ``model-costs`` of PATH.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from annotate import benchdoc
from annotate.trainer.model.accounting import activation_bytes, aggregator_flops, layer_flops
from annotate.trainer.model.baseline import VGGTStyle
from annotate.trainer.model.parity import fixture_outputs
from annotate.trainer.model.vggt_omega import PRESETS, VGGTOmega, preset

PAPER_QUARTER = (2, 6, 9, 14, 17, 20)  # 6 of 24 = the paper's "25 %", the released five plus layer 17


def parity_table(reference: Path) -> str:
    """Max abs difference of every stored upstream output, for both fixtures."""
    lines = ["| fixture | output | shape | max abs error |", "|---|---|---|---|"]
    for name in ("vggt_omega", "vggt"):
        ours, theirs = fixture_outputs(reference / "parity" / name)
        for key in sorted(theirs):
            err = (ours[key] - theirs[key]).abs().max().item()
            lines.append(f"| {name} | `{key}` | {list(theirs[key].shape)} | {err:.1e} |")
    return "\n".join(lines)


def parameters_table() -> str:
    lines = [
        "| preset | blocks | width | encoder (blocks x width) | parameters | register layers |",
        "|---|---|---|---|---|---|",
    ]
    for name, cfg in PRESETS.items():
        with torch.device("meta"):
            model = VGGTOmega(cfg)
        n = sum(p.numel() for p in model.parameters())
        enc = f"{cfg.encoder.depth} x {cfg.encoder.embed_dim}"
        lines.append(f"| {name} | {cfg.depth} | {cfg.embed_dim} | {enc} | {n:,} | {list(cfg.register_layers)} |")
    return "\n".join(lines)


def flops_table(frames: int, size: int) -> str:
    variants = {
        "released (5 of 24, default)": preset("1b"),
        "paper's 25 % (6 of 24)": preset("1b", register_layers=PAPER_QUARTER),
        "all global": preset("1b").with_register_layers("none"),
        "all register": preset("1b").with_register_layers("all"),
    }
    counts = {k: aggregator_flops(lambda c=c: VGGTOmega(c).aggregator, frames, size, size) for k, c in variants.items()}
    base = counts["all global"]
    cfg = preset("1b")
    grid = (size // cfg.patch_size, size // cfg.patch_size)
    per_layer = layer_flops(cfg.embed_dim, cfg.num_heads, cfg.mlp_ratio, 1 + cfg.num_register_tokens, frames, grid)
    lines = [
        f"`1b` aggregator, forward + backward, {frames} frames at {size}x{size}, batch 1:\n",
        "| inter-frame layers | aggregator TFLOP | saved | attention blocks | saved | inter-frame layers | saved |",
        "|---|---|---|---|---|---|---|",
    ]
    inter_base = cfg.depth * per_layer["global"].total
    for name, c in counts.items():
        agg, blocks = c["aggregator"].total, c["attention_blocks"].total
        n_reg = len(variants[name].register_layers)
        inter = (cfg.depth - n_reg) * per_layer["global"].total + n_reg * per_layer["register"].total
        lines.append(
            f"| {name} | {agg / 1e12:.1f} | {1 - agg / base['aggregator'].total:.1%} | {blocks / 1e12:.1f} | "
            f"{1 - blocks / base['attention_blocks'].total:.1%} | {inter / 1e12:.1f} | {1 - inter / inter_base:.1%} |"
        )
    enc = base["encoder"].total
    lines.append(
        f"\nTFLOP. The image encoder adds {enc / 1e12:.1f} TFLOP to every row's aggregator column; attention blocks "
        f"= frame + inter-frame layers. One layer: frame {per_layer['frame'].total / 1e12:.2f}, global "
        f"{per_layer['global'].total / 1e12:.2f}, register {per_layer['register'].total / 1e12:.4f} TFLOP."
    )
    return "\n".join(lines)


def memory_table(frames: int, size: int, names: tuple[str, ...]) -> str:
    lines = [
        f"Bytes saved for backward, one sample of {frames} frames at {size}x{size} (GiB):\n",
        "| preset | activation checkpointing | VGGT-Ω | VGGT-style | ratio |",
        "|---|---|---|---|---|",
    ]
    for name in names:
        for ckpt in (False, True):
            ours = activation_bytes(lambda n=name, c=ckpt: VGGTOmega(preset(n, checkpointing=c)), frames, size, size)
            vggt = activation_bytes(lambda n=name, c=ckpt: VGGTStyle(preset(n, checkpointing=c)), frames, size, size)
            on = "encoder + aggregator" if ckpt else "none"
            lines.append(f"| {name} | {on} | {ours / 2**30:.2f} | {vggt / 2**30:.2f} | {ours / vggt:.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--reference", type=Path, default=Path("../shared/reference"))
    benchdoc.add_argument(parser)
    args = parser.parse_args()
    info = benchdoc.capture(doc=args.doc)
    t0 = time.perf_counter()
    if (args.reference / "parity").is_dir():
        parity = parity_table(args.reference)
        print(parity + "\n")
        note = "Max abs difference between our output and upstream's, CPU, float32."
        benchdoc.write(args.doc, "model-parity", info, note, parity)
    costs = [
        parameters_table(),
        flops_table(args.frames, args.size),
        memory_table(args.frames, args.size, ("tiny", "200m", "1b")),
    ]
    print("\n\n".join(costs))
    note = f"{args.frames} frames at {args.size}x{args.size}, batch 1; meta tensors: nothing is allocated."
    benchdoc.write(args.doc, "model-costs", info, note, *costs)
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()

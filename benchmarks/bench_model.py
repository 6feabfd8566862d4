"""Our models against the upstream parity fixtures, then VGGT-Ω costs on the meta device (nothing allocated):
parameters per preset, aggregator FLOPs of register attention against global attention, and
training-activation bytes against a VGGT-style variant.

    python benchmarks/bench_model.py [--frames 24] [--size 512]

Prints markdown tables for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from annotate.trainer.model.accounting import activation_bytes, aggregator_flops, layer_flops
from annotate.trainer.model.baseline import VGGTStyle
from annotate.trainer.model.parity import fixture_outputs
from annotate.trainer.model.vggt_omega import PRESETS, VGGTOmega, preset

PAPER_QUARTER = (2, 6, 9, 14, 17, 20)  # 6 of 24 = the paper's "25 %", the released five plus layer 17


def parity_table(reference: Path) -> None:
    """Max abs difference of every stored upstream output, for both fixtures."""
    print("| fixture | output | shape | max abs error |")
    print("|---|---|---|---|")
    for name in ("vggt_omega", "vggt"):
        ours, theirs = fixture_outputs(reference / "parity" / name)
        for key in sorted(theirs):
            err = (ours[key] - theirs[key]).abs().max().item()
            print(f"| {name} | `{key}` | {list(theirs[key].shape)} | {err:.1e} |")
    print()


def parameters_table() -> None:
    print("| preset | blocks | width | encoder (blocks x width) | parameters | register layers |")
    print("|---|---|---|---|---|---|")
    for name, cfg in PRESETS.items():
        with torch.device("meta"):
            model = VGGTOmega(cfg)
        n = sum(p.numel() for p in model.parameters())
        enc = f"{cfg.encoder.depth} x {cfg.encoder.embed_dim}"
        print(f"| {name} | {cfg.depth} | {cfg.embed_dim} | {enc} | {n:,} | {list(cfg.register_layers)} |")


def flops_table(frames: int, size: int) -> None:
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
    print(f"\n`1b` aggregator, forward + backward, {frames} frames at {size}x{size}, batch 1:\n")
    print("| inter-frame layers | aggregator TFLOP | saved | attention blocks | saved | inter-frame layers | saved |")
    print("|---|---|---|---|---|---|---|")
    inter_base = cfg.depth * per_layer["global"].total
    for name, c in counts.items():
        agg, blocks = c["aggregator"].total, c["attention_blocks"].total
        n_reg = len(variants[name].register_layers)
        inter = (cfg.depth - n_reg) * per_layer["global"].total + n_reg * per_layer["register"].total
        print(
            f"| {name} | {agg / 1e12:.1f} | {1 - agg / base['aggregator'].total:.1%} | {blocks / 1e12:.1f} | "
            f"{1 - blocks / base['attention_blocks'].total:.1%} | {inter / 1e12:.1f} | {1 - inter / inter_base:.1%} |"
        )
    enc = base["encoder"].total
    print(
        f"\nTFLOP. The image encoder adds {enc / 1e12:.1f} TFLOP to every row's aggregator column; attention blocks "
        f"= frame + inter-frame layers. One layer: frame {per_layer['frame'].total / 1e12:.2f}, global "
        f"{per_layer['global'].total / 1e12:.2f}, register {per_layer['register'].total / 1e12:.4f} TFLOP."
    )


def memory_table(frames: int, size: int, names: tuple[str, ...]) -> None:
    print(f"\nBytes saved for backward, one sample of {frames} frames at {size}x{size} (GiB):\n")
    print("| preset | activation checkpointing | VGGT-Ω | VGGT-style | ratio |")
    print("|---|---|---|---|---|")
    for name in names:
        for ckpt in (False, True):
            ours = activation_bytes(lambda n=name, c=ckpt: VGGTOmega(preset(n, checkpointing=c)), frames, size, size)
            vggt = activation_bytes(lambda n=name, c=ckpt: VGGTStyle(preset(n, checkpointing=c)), frames, size, size)
            on = "encoder + aggregator" if ckpt else "none"
            print(f"| {name} | {on} | {ours / 2**30:.2f} | {vggt / 2**30:.2f} | {ours / vggt:.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--reference", type=Path, default=Path("../shared/reference"))
    args = parser.parse_args()
    t0 = time.perf_counter()
    if (args.reference / "parity").is_dir():
        parity_table(args.reference)
    parameters_table()
    flops_table(args.frames, args.size)
    memory_table(args.frames, args.size, ("tiny", "200m", "1b"))
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()

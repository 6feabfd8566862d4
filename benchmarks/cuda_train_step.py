"""One training step of VGGT-Ω against its VGGT-style counterpart (all global attention, full-resolution DPT
depth and point heads): tokens per second and peak GPU memory, in bf16 autocast on CUDA.

    python benchmarks/cuda_train_step.py [--preset 200m] [--frames 24] [--size 512] [--steps 3] [--checkpointing]

On a machine without CUDA it says so and exits with status 2; ``--device cpu`` runs the same code in float32
(with a small preset, for checking the script itself).
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from annotate.trainer.model.baseline import VGGTStyle
from annotate.trainer.model.vggt_omega import VGGTOmega, preset


def step_cost(model: torch.nn.Module, images: torch.Tensor, steps: int) -> tuple[float, int | None]:
    """Seconds per forward + backward + AdamW step, and peak CUDA bytes (None on the CPU)."""
    opt = torch.optim.AdamW(model.parameters(), lr=1e-5)
    cuda = images.is_cuda
    times = []
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    for _ in range(steps + 1):
        if cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=cuda):
            out = model(images)
        loss = out["depth"].float().mean() + out["depth_conf"].float().mean() + out["pose_enc"].float().square().mean()
        if "world_points" in out:
            loss = loss + out["world_points"].float().abs().mean() + out["world_points_conf"].float().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if cuda:
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    peak = torch.cuda.max_memory_allocated() if cuda else None
    return sum(times[1:]) / steps, peak  # the first step warms up the kernels


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="200m")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--checkpointing", action="store_true")
    parser.add_argument("--device", default="cuda")
    args = parser.parse_args()
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("this benchmark needs a CUDA device (or --device cpu to check the script)", file=sys.stderr)
        return 2
    device = torch.device(args.device)
    cfg = preset(args.preset, checkpointing=args.checkpointing)
    images = torch.rand(1, args.frames, 3, args.size, args.size, device=device)
    tokens = args.frames * (1 + cfg.num_register_tokens + (args.size // cfg.patch_size) ** 2)
    print(f"{args.preset}, {args.frames} frames at {args.size}x{args.size}, {tokens} tokens, "
          f"checkpointing {'on' if args.checkpointing else 'off'}, {device}")  # fmt: skip
    print("| model | s / step | tokens / s | peak memory GiB |")
    print("|---|---|---|---|")
    for name, build in (("VGGT-Ω", VGGTOmega), ("VGGT-style", VGGTStyle)):
        torch.manual_seed(0)
        model = build(cfg).to(device).train()
        seconds, peak = step_cost(model, images, args.steps)
        mem = f"{peak / 2**30:.2f}" if peak is not None else "n/a"
        print(f"| {name} | {seconds:.3f} | {tokens / seconds:,.0f} | {mem} |")
        del model
        if device.type == "cuda":
            torch.cuda.empty_cache()
    return 0


if __name__ == "__main__":
    sys.exit(main())

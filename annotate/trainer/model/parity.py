"""Running our models on the upstream parity fixtures (``reference/parity/vggt_omega`` and ``.../vggt``).

A fixture folder holds ``config.json`` (the upstream constructor arguments), ``state_dict.safetensors``,
``input.safetensors`` (``images`` ``[S, 3, H, W]``) and ``outputs.safetensors`` (every tensor upstream
produced). ``fixture_outputs`` returns our tensors under the same names.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file
from torch import Tensor

from annotate.trainer.model import pose_encoding
from annotate.trainer.model.encoder import EncoderConfig
from annotate.trainer.model.vggt import VGGT, VGGTConfig
from annotate.trainer.model.vggt_omega import OmegaConfig, VGGTOmega


def omega_config(fixture: Path) -> OmegaConfig:
    """The VGGT-Ω configuration of a fixture's ``config.json``."""
    cfg = json.loads((fixture / "config.json").read_text())["constructor"]
    agg, dense = cfg["Aggregator_kwargs"], cfg["DenseHead_kwargs"]
    pe = cfg["patch_embed_DinoVisionTransformer_overrides"]
    width = cfg["VGGTOmega_kwargs"]["embed_dim"]
    return OmegaConfig(
        embed_dim=width,
        depth=agg["depth"],
        num_heads=agg["num_heads"],
        num_register_tokens=agg["num_register_tokens"],
        register_layers=tuple(agg["register_attention_block_indices"]),
        cached_layers=tuple(agg["cached_layer_indices"]),
        encoder=EncoderConfig(embed_dim=width, depth=pe["depth"], num_heads=pe["num_heads"]),
        dense_features=dense["features"],
        dense_out_channels=tuple(dense["out_channels"]),
    )


def vggt_config(fixture: Path) -> VGGTConfig:
    """The VGGT configuration of a fixture's ``config.json``."""
    cfg = json.loads((fixture / "config.json").read_text())["constructor"]
    pe, dpt = cfg["patch_embed_vit_large_overrides"], cfg["DPTHead_kwargs_both_heads"]
    return VGGTConfig(
        embed_dim=cfg["VGGT_kwargs"]["embed_dim"],
        depth=cfg["Aggregator_kwargs"]["depth"],
        num_heads=cfg["Aggregator_kwargs"]["num_heads"],
        encoder_depth=pe["depth"],
        encoder_heads=pe["num_heads"],
        dpt_features=dpt["features"],
        dpt_out_channels=tuple(dpt["out_channels"]),
        dpt_layers=tuple(dpt["intermediate_layer_idx"]),
    )


def fixture_outputs(fixture: str | Path) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
    """(ours, upstream's) output tensors of a VGGT-Ω or VGGT fixture, under the fixture's names."""
    fixture = Path(fixture)
    omega = "VGGTOmega_kwargs" in json.loads((fixture / "config.json").read_text())["constructor"]
    model = (VGGTOmega(omega_config(fixture)) if omega else VGGT(vggt_config(fixture))).eval()
    model.load_state_dict(load_file(str(fixture / "state_dict.safetensors")), strict=True)
    images = load_file(str(fixture / "input.safetensors"))["images"]
    seen: dict[str, object] = {}
    model.aggregator.patch_embed.register_forward_hook(lambda m, i, o: seen.setdefault("patches", o))
    model.aggregator.register_forward_hook(lambda m, i, o: seen.setdefault("layers", o))
    with torch.no_grad():
        out = model(images, return_tokens=True) if omega else model(images)
    extrinsics, intrinsics = pose_encoding.decode(out["pose_enc"], tuple(images.shape[-2:]))
    ours = {"pose_enc": out["pose_enc"], "depth": out["depth"], "depth_conf": out["depth_conf"]}
    ours |= {"decoded.extrinsics": extrinsics, "decoded.intrinsics": intrinsics}
    ours["patch_embed.x_norm_patchtokens"] = seen["patches"]
    layers = seen["layers"]
    ours |= {f"aggregator.layer_{i:02d}": t for i, t in enumerate(layers) if t is not None}
    if omega:
        ours["camera_and_register_tokens"] = out["camera_and_register_tokens"]
    else:
        ours |= {"world_points": out["world_points"], "world_points_conf": out["world_points_conf"]}
        ours |= {f"pose_enc_iter_{i}": p for i, p in enumerate(out["pose_enc_list"])}
    return ours, load_file(str(fixture / "outputs.safetensors"))

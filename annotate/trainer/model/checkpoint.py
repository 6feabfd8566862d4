"""Reading model weights from local files and loading them strictly, with errors that say what does not fit.

Formats: ``.safetensors`` and PyTorch ``.pt``/``.pth`` (read with ``weights_only=True``, so a file cannot run
code). A ``.pt`` may hold the state dict itself or wrap it under ``model`` or ``state_dict``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from torch import Tensor, nn

# Pre-release VGGT-Ω key names and their released forms, first match wins (upstream docs/checkpoint_key_renames.md).
# They apply only to a file in the pre-release layout: there ``camera_head.token_norm`` names the trunk norm.
OMEGA_PRE_RELEASE_RENAMES: tuple[tuple[str, str], ...] = (
    ("patch_embed.", "aggregator.patch_embed."),
    ("aggregator.global_blocks.", "aggregator.inter_frame_blocks."),
    ("depth_head.", "dense_head."),
    ("camera_head.extra_attention_pre_norm.", "camera_head.token_norm."),
    ("camera_head.extra_attention_blocks.", "camera_head.trunk."),
    ("camera_head.token_norm.", "camera_head.trunk_norm."),
    ("camera_head.pose_branch.", "camera_head.camera_branch."),
)
_PRE_RELEASE_MARKERS = ("aggregator.global_blocks.", "depth_head.", "camera_head.extra_attention_blocks.")


class CheckpointError(ValueError):
    """A weight file is missing, unreadable or of an unknown layout."""


class CheckpointMismatch(CheckpointError):
    """A state dict does not fit a model: lists the missing, unexpected and wrongly shaped keys."""

    def __init__(
        self,
        source: str,
        missing: Sequence[str],
        unexpected: Sequence[str],
        shapes: Sequence[tuple[str, tuple[int, ...], tuple[int, ...]]],
    ) -> None:
        self.missing, self.unexpected, self.shapes = list(missing), list(unexpected), list(shapes)
        lines = [f"{source} does not fit the model:"]
        if missing:
            lines.append(f"  {len(missing)} missing keys: {_preview(missing)}")
        if unexpected:
            lines.append(f"  {len(unexpected)} unexpected keys: {_preview(unexpected)}")
        if shapes:
            shown = ", ".join(f"{k} file {tuple(f)} model {tuple(m)}" for k, f, m in shapes[:5])
            lines.append(f"  {len(shapes)} keys with other shapes: {shown}{' ...' if len(shapes) > 5 else ''}")
        super().__init__("\n".join(lines))


def _preview(keys: Sequence[str], n: int = 8) -> str:
    return ", ".join(keys[:n]) + (f" ... (+{len(keys) - n})" if len(keys) > n else "")


def read_state_dict(path: str | Path) -> dict[str, Tensor]:
    """Tensors of a local weight file, on the CPU."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"weight file {path} does not exist; give the path of a local checkpoint")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return dict(load_file(str(path), device="cpu"))
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for a corrupt or foreign file
        raise CheckpointError(f"cannot read {path} as a PyTorch checkpoint: {err}") from err
    for key in ("model", "state_dict"):
        if isinstance(obj, Mapping) and isinstance(obj.get(key), Mapping):
            obj = obj[key]
    if not isinstance(obj, Mapping) or not all(isinstance(v, Tensor) for v in obj.values()):
        raise CheckpointError(f"{path} holds no state dict of tensors")
    return dict(obj)


def rename_keys(state: Mapping[str, Tensor], rules: Sequence[tuple[str, str]]) -> dict[str, Tensor]:
    """Apply the first matching prefix rule to each key; two keys mapping to one is an error."""
    out: dict[str, Tensor] = {}
    for key, value in state.items():
        new = next((dst + key[len(src) :] for src, dst in rules if key.startswith(src)), key)
        if new in out:
            raise CheckpointError(f"renaming {key!r} collides with an existing key {new!r}")
        out[new] = value
    return out


def to_release_keys(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """VGGT-Ω state dict in the released key names, whichever layout the file uses."""
    if any(k.startswith(_PRE_RELEASE_MARKERS) for k in state):
        return rename_keys(state, OMEGA_PRE_RELEASE_RENAMES)
    return rename_keys(state, [("camera_head.pose_branch.", "camera_head.camera_branch.")])


def mismatch(model: nn.Module, state: Mapping[str, Tensor], source: str) -> CheckpointMismatch | None:
    """The differences between ``state`` and ``model.state_dict()`` (keys and shapes), or None."""
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    shapes = [
        (k, tuple(state[k].shape), tuple(v.shape))
        for k, v in expected.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    return CheckpointMismatch(source, missing, unexpected, shapes) if missing or unexpected or shapes else None


def strict_load(model: nn.Module, state: Mapping[str, Tensor], source: str = "state dict") -> None:
    """``model.load_state_dict(state, strict=True)``, raising ``CheckpointMismatch`` with every difference."""
    error = mismatch(model, state, source)
    if error is not None:
        raise error
    model.load_state_dict(state, strict=True)

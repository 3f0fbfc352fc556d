"""A training batch, from samples to the network: `TrainSample`, `TrainBatch`, `collate`, and
`prepare_batch` (the batch on the run's device at the network size, K scaled with the images).

The fields are listed once, in `TrainSample`; `IMAGE_FIELDS` names its (3, H, W) images.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import default_collate

from indoordepth.inference.network_input import resize_with_intrinsics


@dataclass
class TrainSample:
    """One training sample at H×W: the shards' 256×320 or the network's size. Images are RGB float32 in [0, 1].

    `target`, `source_before`, `source_after` keep the original colours (for the losses);
    the `*_aug` images are the network inputs, colour-jittered when `jittered` (otherwise the
    very same tensors). Flipping (`flipped`) applies to all images, K, key sets and depth.
    """

    target: Tensor  # (3, H, W)
    source_before: Tensor  # (3, H, W), the frame before the target
    source_after: Tensor  # (3, H, W), the frame after the target
    target_aug: Tensor  # (3, H, W)
    source_before_aug: Tensor  # (3, H, W)
    source_after_aug: Tensor  # (3, H, W)
    K: Tensor  # (3, 3) float32 intrinsics at H×W
    plane_keysets: Tensor  # (4, Kp) int64 flat target-pixel indices v·W + u
    line_keysets: Tensor  # (3, Kl) int64
    plane_valid: bool  # False: the target has no plane and the sets are degenerate (all pixel 0)
    line_valid: bool  # False: the target has no segment, degenerate sets
    flipped: bool
    jittered: bool
    index: int  # global sample index in the dataset
    epoch: int
    depth: Tensor | None = None  # (1, H, W) float32 metres, 0 = none; only from shards with depth


@dataclass
class TrainBatch:
    """A batch of B samples: the fields of `TrainSample` stacked along a new first dimension."""

    target: Tensor  # (B, 3, H, W)
    source_before: Tensor  # (B, 3, H, W)
    source_after: Tensor  # (B, 3, H, W)
    target_aug: Tensor  # (B, 3, H, W)
    source_before_aug: Tensor  # (B, 3, H, W)
    source_after_aug: Tensor  # (B, 3, H, W)
    K: Tensor  # (B, 3, 3) float32
    plane_keysets: Tensor  # (B, 4, Kp) int64
    line_keysets: Tensor  # (B, 3, Kl) int64
    plane_valid: Tensor  # (B,) bool
    line_valid: Tensor  # (B,) bool
    flipped: Tensor  # (B,) bool
    jittered: Tensor  # (B,) bool
    index: Tensor  # (B,) int64
    epoch: Tensor  # (B,) int64
    depth: Tensor | None = None  # (B, 1, H, W) float32 metres

    def __len__(self) -> int:
        return self.target.shape[0]

    def _map(self, fn: Callable[[Tensor], Tensor]) -> TrainBatch:
        return replace(
            self, **{f.name: fn(getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) is not None}
        )

    def to(self, device: torch.device | str, non_blocking: bool = True) -> TrainBatch:
        """The batch on `device` (asynchronous copies from pinned memory when non_blocking)."""
        return self._map(lambda t: t.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> TrainBatch:
        """The batch in page-locked memory; called by DataLoader(pin_memory=True)."""
        return self._map(lambda t: t.pin_memory())


# The (B, 3, H, W) image fields of a TrainBatch.
IMAGE_FIELDS = ("target", "source_before", "source_after", "target_aug", "source_before_aug", "source_after_aug")


def collate(samples: Sequence[TrainSample]) -> TrainBatch:
    """Stack samples into a TrainBatch (depth present iff every sample has it)."""
    if not samples:
        raise ValueError("cannot collate an empty list of samples")
    with_depth = sum(s.depth is not None for s in samples)
    if with_depth not in (0, len(samples)):
        raise ValueError(f"cannot collate {with_depth} samples with depth and {len(samples) - with_depth} without")

    def stack(name: str) -> Tensor:
        # default_collate stacks straight into shared memory inside a worker (one copy less).
        return default_collate([getattr(s, name) for s in samples])

    def flags(name: str, dtype: torch.dtype) -> Tensor:
        return torch.tensor([getattr(s, name) for s in samples], dtype=dtype)

    stacked = (*IMAGE_FIELDS, "K", "plane_keysets", "line_keysets")
    return TrainBatch(
        **{name: stack(name) for name in stacked},
        **{name: flags(name, torch.bool) for name in ("plane_valid", "line_valid", "flipped", "jittered")},
        index=flags("index", torch.int64),
        epoch=flags("epoch", torch.int64),
        depth=stack("depth") if with_depth else None,
    )


def resize_keysets(keysets: Tensor, src: tuple[int, int], dst: tuple[int, int]) -> Tensor:
    """Flat pixel indices v·W + u at src (W, H) → nearest pixel at dst (W, H)."""
    (sw, sh), (dw, dh) = src, dst
    v, u = keysets // sw, keysets % sw
    u = ((u.float() + 0.5) * dw / sw - 0.5).round().clamp(0, dw - 1).long()
    v = ((v.float() + 0.5) * dh / sh - 0.5).round().clamp(0, dh - 1).long()
    return v * dw + u


def resize_batch(batch: TrainBatch, width: int, height: int) -> TrainBatch:
    """The batch at another network resolution: area-resized images, scaled K, remapped key sets.

    Shards are 320×256; a smaller size makes CPU runs (demo, tests) affordable. K follows the
    shards' convention (fx·s, cx·s).
    """
    src = (batch.target.shape[-1], batch.target.shape[-2])
    if src == (width, height):
        return batch
    changes: dict[str, Tensor] = {}
    for name in IMAGE_FIELDS:  # the six images share K: each call scales it alike
        changes[name], changes["K"] = resize_with_intrinsics(getattr(batch, name), batch.K, (width, height))
    changes["plane_keysets"] = resize_keysets(batch.plane_keysets, src, (width, height))
    changes["line_keysets"] = resize_keysets(batch.line_keysets, src, (width, height))
    if batch.depth is not None:
        changes["depth"] = F.interpolate(batch.depth, size=(height, width), mode="nearest")
    return replace(batch, **changes)


def prepare_batch(
    batch: TrainBatch, device: torch.device, size: tuple[int, int], channels_last: bool = False
) -> TrainBatch:
    """The batch on `device` at network size (W, H), its images channels_last on CUDA when asked."""
    batch = resize_batch(batch.to(device), *size)
    if device.type == "cuda" and channels_last:
        batch = replace(
            batch, **{name: getattr(batch, name).contiguous(memory_format=torch.channels_last) for name in IMAGE_FIELDS}
        )
    return batch

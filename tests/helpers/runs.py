"""indoor-train options for tiny but real runs of the session's tiny shards."""

from __future__ import annotations

# 64×64 network input, batch 2, no residual pose block.
TINY_NET = ["--image-size", "64x64", "--batch-size", "2", "--residual-blocks", "0"]
# ... trained in this process (no loader workers) on the CPU; each test adds its steps, logging and checks.
TINY_TRAIN = [*TINY_NET, "--workers", "0", "--device", "cpu"]

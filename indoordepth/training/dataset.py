"""The training dataset over verified shard folders, its typed batch, and a resumable loader.

Randomness. Every random choice of a sample (flip, jitter, key sets) comes from its own
generator, `np.random.SeedSequence([seed, epoch, index])`. A sample therefore depends only on the
run seed, the epoch and its global index, never on the worker that loads it, the number of
workers or the order of loading: stronger than per-worker streams, and no two samples or workers
share a stream. The shuffle is `torch.randperm` seeded with seed + epoch (DistributedSampler's
rule). No global RNG (numpy, random, torch) is used.

Epochs and persistent workers. A persistent worker holds its own copy of the dataset, so
`dataset.set_epoch` in the main process would not reach it. `ResumableSampler` therefore yields
keys (epoch, index) from the main process; `ShardDataset[(epoch, index)]` uses the key's epoch,
and `ShardDataset[index]` the dataset's own (`set_epoch`) for direct use.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from functools import partial
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset, Sampler

from indoordepth.config import NUM_LINE_SETS, NUM_PLANE_SETS
from indoordepth.errors import IndoorDepthError
from indoordepth.inference.network_input import resize_with_intrinsics, to_unit_float
from indoordepth.machine import exit_with
from indoordepth.pipeline.manifest import ManifestError, load_manifest, shard_path
from indoordepth.pipeline.manifest import verify as verify_manifest
from indoordepth.pipeline.shards import ShardFormatError, ShardReader
from indoordepth.provenance import sha256_file
from indoordepth.training.augment import Augmentation, AugmentConfig, hflip_sample, jitter
from indoordepth.training.batch import TrainSample, collate, resize_keysets
from indoordepth.training.keysets import (
    POINTS_PER_LINE_SET,
    POINTS_PER_PLANE_SET,
    line_keysets,
    plane_keysets,
)

SampleKey = tuple[int, int]  # (epoch, global sample index)


class DatasetError(IndoorDepthError):
    """Shard folders that cannot be trained on: unverified, foreign, inconsistent or empty."""


class ShardDataset(Dataset[TrainSample]):
    """Training samples of one or more build-shards OUT_DIRs, in folder then manifest order.

    folders: shard folders (each with manifest.json and shards/); seed ≥ 0: the run seed;
    augment: flip and colour jitter as `augment_config` says; verify: re-hash every shard against
    its manifest first (slow on the full set; False lists the shards from the manifest unchecked);
    size: the network's (W, H) when smaller than the shards' — each sample is area-resized there
    (K scaled, key sets remapped, depth nearest) before the colour jitter, which then works on
    the pixels the network sees (at 96×64 a tenth of the work, in the loader's processes).
    The HDF5 files are opened lazily, once per process (DataLoader worker).
    """

    def __init__(
        self,
        folders: Sequence[Path],
        seed: int,
        augment: bool = True,
        num_plane_sets: int = NUM_PLANE_SETS,
        num_line_sets: int = NUM_LINE_SETS,
        verify: bool = True,
        augment_config: AugmentConfig | None = None,
        size: tuple[int, int] | None = None,
    ) -> None:
        if seed < 0:
            raise DatasetError(f"the seed must be >= 0, got {seed}")
        if num_plane_sets < 0 or num_line_sets < 0:
            raise DatasetError(f"key-set counts must be >= 0, got {num_plane_sets}, {num_line_sets}")
        if not folders:
            raise DatasetError("no shard folders given")
        self.seed = seed
        self.augment = augment
        self.augment_config = augment_config or AugmentConfig()
        self.num_plane_sets = num_plane_sets
        self.num_line_sets = num_line_sets
        self.size = size
        self.epoch = 0
        self.folders = [Path(f) for f in folders]
        # Per folder, from its manifest: what names the training data in run.json and checkpoints.
        self.provenance, self.readers = _open_shard_folders(self.folders, verify)
        if not self.readers:
            raise DatasetError(f"no samples in {', '.join(map(str, self.folders))}")
        depth = {r.has_depth for r in self.readers}
        if len(depth) > 1:
            raise DatasetError("the shards mix frames with and without depth; use folders built alike")
        self.has_depth = depth.pop()
        # Global index i lives in shard s = searchsorted(ends, i, 'right') at i − starts[s].
        self._ends = np.cumsum([len(r) for r in self.readers])
        self._starts = self._ends - [len(r) for r in self.readers]

    def __len__(self) -> int:
        return int(self._ends[-1])

    def set_epoch(self, epoch: int) -> None:
        """The epoch used by integer indices (keys from ResumableSampler carry their own)."""
        self.epoch = epoch

    def generator(self, epoch: int, index: int) -> np.random.Generator:
        """The random stream of sample `index` in `epoch` (see the module docstring)."""
        return np.random.default_rng(np.random.SeedSequence([self.seed, epoch, index]))

    def __getitem__(self, key: int | SampleKey) -> TrainSample:
        epoch, index = (int(key[0]), int(key[1])) if isinstance(key, tuple) else (self.epoch, int(key))
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} out of range 0..{len(self) - 1}")
        if epoch < 0:
            raise IndexError(f"epoch must be >= 0, got {epoch}")
        shard = int(np.searchsorted(self._ends, index, side="right"))
        sample = self.readers[shard].sample(index - int(self._starts[shard]))
        rng = self.generator(epoch, index)
        augmentation = Augmentation.draw(rng, self.augment_config) if self.augment else Augmentation()
        if augmentation.flip:
            sample = hflip_sample(sample, self.augment_config.flip_cx)
        # Views (3, H, W) of one NHWC block: no transposing copy here; collate stacks them contiguous.
        frames = to_unit_float(torch.from_numpy(np.stack([sample.target, sample.source_before, sample.source_after])))
        height, width = sample.planes.shape
        K = torch.from_numpy(sample.K.astype(np.float32))
        depth = None if sample.depth is None else torch.from_numpy(np.ascontiguousarray(sample.depth))[None]
        size = self.size or (width, height)
        if size != (width, height):
            frames, K = resize_with_intrinsics(frames, K[None], size)
            frames, K = frames.contiguous(memory_format=torch.channels_last), K[0]
            depth = None if depth is None else F.interpolate(depth[None], size=size[::-1], mode="nearest")[0]
        originals = frames.unbind(0)
        if augmentation.jitter is None:
            inputs = originals
        else:
            jittered = jitter(frames.permute(0, 2, 3, 1).numpy(), augmentation.jitter)
            inputs = torch.from_numpy(jittered).permute(0, 3, 1, 2).unbind(0)
        planes = plane_keysets(sample.planes, rng, self.num_plane_sets, POINTS_PER_PLANE_SET)
        lines = line_keysets(sample.lines, width, height, rng, self.num_line_sets, POINTS_PER_LINE_SET)
        plane_indices, line_indices = torch.from_numpy(planes.indices), torch.from_numpy(lines.indices)
        if size != (width, height):
            plane_indices = resize_keysets(plane_indices, (width, height), size)
            line_indices = resize_keysets(line_indices, (width, height), size)
        return TrainSample(
            target=originals[0],
            source_before=originals[1],
            source_after=originals[2],
            target_aug=inputs[0],
            source_before_aug=inputs[1],
            source_after_aug=inputs[2],
            K=K,
            plane_keysets=plane_indices,
            line_keysets=line_indices,
            plane_valid=planes.valid,
            line_valid=lines.valid,
            flipped=augmentation.flip,
            jittered=augmentation.jitter is not None,
            index=index,
            epoch=epoch,
            depth=depth,
        )


class ResumableSampler(Sampler[SampleKey]):
    """Per-epoch order of one rank as (epoch, index) keys, resumable mid-epoch.

    The index order is exactly DistributedSampler's for the same seed, epoch, shuffle, drop_last,
    rank and world_size (randperm seeded with seed + epoch; the tail padded by repetition or
    dropped so every rank gets the same count). `set_epoch(e)` selects the epoch and clears the
    skip; `skip(n)` then starts the epoch after this rank's first n samples, so a run resumed at
    epoch e after n samples sees the same remaining order.
    """

    def __init__(
        self,
        num_samples: int,
        seed: int,
        shuffle: bool = True,
        drop_last: bool = False,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if num_samples <= 0:
            raise ValueError(f"num_samples must be > 0, got {num_samples}")
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"need 0 <= rank < world_size, got rank {rank}, world_size {world_size}")
        self.dataset_size = num_samples
        self.seed = seed
        self.shuffle = shuffle
        self.drop_last = drop_last
        self.rank = rank
        self.world_size = world_size
        self.epoch = 0
        self._skip = 0
        if drop_last and num_samples % world_size:
            self.samples_per_rank = math.ceil((num_samples - world_size) / world_size)
        else:
            self.samples_per_rank = math.ceil(num_samples / world_size)
        if self.samples_per_rank == 0:
            raise DatasetError(f"{num_samples} samples leave none for each of {world_size} ranks with drop_last")

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch of the next iteration, from its start."""
        if epoch < 0:
            raise ValueError(f"epoch must be >= 0, got {epoch}")
        self.epoch = epoch
        self._skip = 0

    def skip(self, num_samples: int) -> None:
        """Start the current epoch after this rank's first `num_samples` samples (batches × batch size)."""
        if not 0 <= num_samples <= self.samples_per_rank:
            raise ValueError(f"can skip 0..{self.samples_per_rank} samples of the epoch, got {num_samples}")
        self._skip = num_samples

    def indices(self) -> list[int]:
        """This rank's full index order of the current epoch (no skip applied)."""
        n = self.dataset_size
        if self.shuffle:
            generator = torch.Generator()
            generator.manual_seed(self.seed + self.epoch)
            order = torch.randperm(n, generator=generator).tolist()
        else:
            order = list(range(n))
        total = self.samples_per_rank * self.world_size
        if total > n:
            order = (order * math.ceil(total / n))[:total]
        else:
            order = order[:total]
        return order[self.rank : total : self.world_size]

    def __iter__(self) -> Iterator[SampleKey]:
        return iter([(self.epoch, i) for i in self.indices()[self._skip :]])

    def __len__(self) -> int:
        return self.samples_per_rank - self._skip


def _init_worker(owner: int, worker_id: int) -> None:
    # Under forkserver a worker's parent is the forkserver, which torch's watchdog watches and which lives
    # as long as a worker holds its "alive" pipe: after kill -9 of the owner neither would ever exit. A
    # worker that exits with the owner breaks the cycle; the forkserver and resource tracker follow.
    exit_with(owner)
    # One OpenCV thread per worker: the workers are the parallelism; a pool per worker oversubscribes.
    # Safe only in a fresh process: in a forked child this call waits forever on the parent's pool.
    cv2.setNumThreads(1)


def loader_sampler(loader: DataLoader) -> ResumableSampler:
    """The ResumableSampler of a loader that `make_loader` made (DataLoader types it as any sampler)."""
    return cast(ResumableSampler, loader.sampler)


def make_loader(
    dataset: ShardDataset,
    batch_size: int,
    shuffle: bool,
    num_workers: int,
    seed: int,
    drop_last: bool,
    rank: int = 0,
    world_size: int = 1,
    prefetch_factor: int = 4,
    pin_memory: bool | None = None,
    start_method: str = "forkserver",
) -> DataLoader:
    """A DataLoader of TrainBatch over `dataset` with a ResumableSampler (`loader.sampler`).

    Call `loader_sampler(loader).set_epoch(e)` before each epoch (and `skip(n)` to resume mid-epoch).
    rank/world_size split the data as DistributedSampler does (world_size 1: one process).
    drop_last drops the incomplete last batch, and with several ranks the tail that does not
    divide evenly. Workers persist across epochs and prefetch `prefetch_factor` batches each;
    memory is pinned by default when CUDA is available. Workers start by `start_method`
    ("forkserver" or "spawn"; not "fork": forking a parent that runs threads — CUDA, OpenCV's
    pool, the pin-memory thread — can deadlock the child, as OpenCV's pool does). The workers,
    and so the forkserver and the resource tracker, exit when the process that made the loader
    dies, even by kill -9.
    """
    if batch_size < 1 or num_workers < 0:
        raise ValueError(f"need batch_size >= 1 and num_workers >= 0, got {batch_size}, {num_workers}")
    if start_method not in ("forkserver", "spawn"):
        raise ValueError(f"start_method must be 'forkserver' or 'spawn', got {start_method!r}")
    sampler = ResumableSampler(
        len(dataset), seed, shuffle=shuffle, drop_last=drop_last, rank=rank, world_size=world_size
    )
    workers: dict[str, Any] = (
        {
            "persistent_workers": True,
            "prefetch_factor": prefetch_factor,
            "worker_init_fn": partial(_init_worker, os.getpid()),
            "multiprocessing_context": start_method,
        }
        if num_workers > 0
        else {}
    )
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate,
        pin_memory=torch.cuda.is_available() if pin_memory is None else pin_memory,
        drop_last=drop_last,
        generator=torch.Generator().manual_seed(seed),
        **workers,
    )


def _open_shard_folders(folders: list[Path], verify: bool) -> tuple[list[dict[str, str]], list[ShardReader]]:
    """Each folder's provenance and the readers of its non-empty shards; a dataset or shard given twice is refused."""
    provenance: list[dict[str, str]] = []
    readers: list[ShardReader] = []
    shards: dict[str, Path] = {}  # content_sha256 → the shard file that holds it
    datasets: dict[str, Path] = {}  # dataset_sha256 → the folder that holds it
    for folder in folders:
        try:
            manifest = verify_manifest(folder) if verify else load_manifest(folder)
        except ManifestError as err:
            raise DatasetError(f"refusing shard folder {folder}: {err}") from err
        if not manifest["shards"]:
            raise DatasetError(f"refusing shard folder {folder}: no shards in its manifest")
        digest = str(manifest.get("dataset_sha256", ""))
        if digest and digest in datasets:
            raise DatasetError(
                f"shard folders {datasets[digest]} and {folder} hold the same dataset (dataset_sha256 "
                f"{digest[:12]}…): every frame would be used twice; give each dataset once"
            )
        datasets[digest] = folder
        provenance.append(
            {
                "folder": str(folder.resolve()),
                "dataset_sha256": str(manifest.get("dataset_sha256", "")),
                "manifest_sha256": sha256_file(folder / "manifest.json"),
            }
        )
        readers += _shard_readers(folder, manifest, shards)
    return provenance, readers


def _shard_readers(folder: Path, manifest: dict, shards: dict[str, Path]) -> list[ShardReader]:
    """The readers of `folder`'s non-empty shards; `shards` (content_sha256 → file) refuses one given twice."""
    readers = []
    for entry in manifest["shards"]:
        path = shard_path(folder, entry["file"])
        content = entry.get("content_sha256")
        if content in shards:
            raise DatasetError(
                f"{path} holds the same frames as {shards[content]} (content_sha256 {content[:12]}…): "
                "they would be used twice; give each shard folder once (a merged folder or its partitions)"
            )
        if content is not None:
            shards[content] = path
        try:
            reader = ShardReader(path)
        except ShardFormatError as err:
            raise DatasetError(f"refusing shard folder {folder}: {err}") from err
        if len(reader):
            readers.append(reader)
    return readers

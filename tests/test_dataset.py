"""ShardDataset on real shards: verification, typed samples, augmentation, seeding, loader and resume."""

from __future__ import annotations

import json
import shutil
from dataclasses import fields, replace
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DistributedSampler
from torch.utils.data._utils.pin_memory import pin_memory as loader_pin_memory

from indoordepth.camera import TRAIN_HEIGHT as H
from indoordepth.camera import TRAIN_K
from indoordepth.camera import TRAIN_WIDTH as W
from indoordepth.cli.prep import main
from indoordepth.pipeline.shards import ShardReader
from indoordepth.training.augment import Augmentation, hflip_sample, jitter
from indoordepth.training.batch import IMAGE_FIELDS, TrainBatch, collate, resize_batch
from indoordepth.training.dataset import DatasetError, ResumableSampler, ShardDataset, make_loader

SMALL = ["--stride", "2", "--source-offset", "2", "--no-progress", "--workers", "1"]
TWO_SCENES = {"bedroom_0001": ("nyu_0", 10), "living_room_0001": ("nyu_1", 10)}


def build(root: Path, out: Path, *extra: str) -> Path:
    assert main(["build-shards", str(root), str(out), *SMALL, *extra]) == 0
    return out


@pytest.fixture(scope="module")
def built_once(tmp_path_factory) -> dict[str, Path]:
    """Shard folders built by the first test that asks, copied for the others (a build takes ~1 s)."""
    return {"dir": tmp_path_factory.mktemp("built")}


@pytest.fixture
def shards(make_raw_root, tmp_path, built_once) -> Path:
    """A private copy of two real scenes in two shards with depth: 6 samples."""
    if "out" not in built_once:
        built_once["out"] = build(
            make_raw_root(TWO_SCENES), built_once["dir"] / "out", "--with-depth", "--shard-frames", "5"
        )
    return Path(shutil.copytree(built_once["out"], tmp_path / "out"))


def shard_paths(out: Path) -> list[Path]:
    return sorted((out / "shards").glob("*.h5"))


def assert_samples_equal(a, b) -> None:
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, torch.Tensor):
            assert torch.equal(x, y), f.name
        else:
            assert x == y, f.name


@pytest.mark.slow
def test_samples_come_from_the_shards_with_keysets_on_the_target(shards):
    dataset = ShardDataset([shards], seed=0, augment=False)
    readers = [ShardReader(p) for p in shard_paths(shards)]
    raw = [r.sample(i) for r in readers for i in range(len(r))]
    assert len(dataset) == len(raw) == 6 and dataset.has_depth
    for index, expected in enumerate(raw):
        sample = dataset[index]
        assert sample.index == index and not sample.flipped and not sample.jittered
        for name in ("target", "source_before", "source_after"):
            image = getattr(sample, name)
            assert image.shape == (3, H, W) and image.dtype == torch.float32
            np.testing.assert_allclose(image.permute(1, 2, 0).numpy(), getattr(expected, name) / 255.0, atol=1e-7)
            assert getattr(sample, f"{name}_aug") is image
        np.testing.assert_allclose(sample.K.numpy(), TRAIN_K, rtol=1e-6)
        np.testing.assert_array_equal(sample.depth[0].numpy(), expected.depth)
        assert sample.plane_keysets.shape == (4, 512) and sample.line_keysets.shape == (3, 128)
        assert sample.plane_valid and sample.line_valid
        labels = expected.planes.ravel()[sample.plane_keysets.numpy()]
        assert np.all(labels >= 1) and np.all(labels == labels[0])
        rows, cols = np.divmod(sample.line_keysets.numpy(), W)
        assert rows.max() < H and cols.max() < W


def test_augmentation_flips_everything_and_jitters_only_the_inputs(shards):
    plain = ShardDataset([shards], seed=0, augment=False, verify=False)
    augmented = ShardDataset([shards], seed=0, verify=False)
    seen_flip = seen_jitter = False
    for epoch in range(4):
        for index in range(len(plain)):
            a, p = augmented[(epoch, index)], plain[(epoch, index)]
            seen_flip |= a.flipped
            seen_jitter |= a.jittered
            mirror = (lambda t: t.flip(-1)) if a.flipped else (lambda t: t)
            for name in ("target", "source_before", "source_after"):
                assert torch.equal(getattr(a, name), mirror(getattr(p, name))), "losses see the original colours"
                if a.jittered:
                    assert not torch.equal(getattr(a, f"{name}_aug"), getattr(a, name))
                else:
                    assert getattr(a, f"{name}_aug") is getattr(a, name)
            assert torch.equal(a.depth, mirror(p.depth))
            expected_cx = W - 1 - TRAIN_K[0, 2] if a.flipped else TRAIN_K[0, 2]
            assert a.K[0, 2].item() == pytest.approx(expected_cx)
            if a.flipped:  # key sets are drawn on the flipped labels
                labels = np.ascontiguousarray(
                    ShardReader(shard_paths(shards)[index // 3]).sample(index % 3).planes[:, ::-1]
                ).ravel()[a.plane_keysets.numpy()]
                assert np.all(labels >= 1) and np.all(labels == labels[0])
    assert seen_flip and seen_jitter


def test_a_sample_depends_only_on_seed_epoch_and_index(shards):
    dataset = ShardDataset([shards], seed=7, verify=False)
    again = ShardDataset([shards], seed=7, verify=False)
    other_seed = ShardDataset([shards], seed=8, verify=False)
    for index in (5, 0, 3):  # any order
        assert_samples_equal(dataset[(2, index)], again[(2, index)])
    dataset.set_epoch(2)
    assert_samples_equal(dataset[4], again[(2, 4)])
    assert not torch.equal(dataset[(2, 4)].plane_keysets, other_seed[(2, 4)].plane_keysets)
    # Another epoch draws other key sets and another augmentation.
    epoch0 = [dataset[(0, i)] for i in range(len(dataset))]
    epoch1 = [dataset[(1, i)] for i in range(len(dataset))]
    assert all(not torch.equal(a.plane_keysets, b.plane_keysets) for a, b in zip(epoch0, epoch1, strict=True))
    assert any(not torch.equal(a.target_aug, b.target_aug) for a, b in zip(epoch0, epoch1, strict=True))


@pytest.mark.slow
def test_batches_do_not_depend_on_the_number_of_workers(shards):
    dataset = ShardDataset([shards], seed=3, verify=False)
    runs = []
    for workers in (0, 2):
        loader = make_loader(dataset, batch_size=4, shuffle=True, num_workers=workers, seed=3, drop_last=False)
        batches = []
        for epoch in (0, 1):  # persistent workers see the epoch through the sampler's keys
            loader.sampler.set_epoch(epoch)
            batches += list(loader)
        runs.append(batches)
    assert [len(b) for b in runs[0]] == [4, 2, 4, 2]
    for a, b in zip(*runs, strict=True):
        assert isinstance(a, TrainBatch) and a.depth is not None and a.depth.shape == (len(a), 1, H, W)
        for f in fields(a):
            assert torch.equal(getattr(a, f.name), getattr(b, f.name)), f.name
    assert runs[0][0].epoch.tolist() == [0] * 4 and runs[0][2].epoch.tolist() == [1] * 4
    assert sorted(torch.cat([b.index for b in runs[0][:2]]).tolist()) == list(range(6))
    assert runs[0][0].plane_keysets.shape == (4, 4, 512) and runs[0][0].line_valid.dtype == torch.bool


@pytest.mark.parametrize(
    "n, world_size, shuffle, drop_last",
    [(7, 1, True, False), (7, 3, True, False), (7, 3, False, True), (20, 3, True, True)],
)
def test_sampler_matches_distributed_sampler_and_resumes(n, world_size, shuffle, drop_last):
    for rank in range(world_size):
        ours = ResumableSampler(n, seed=11, shuffle=shuffle, drop_last=drop_last, rank=rank, world_size=world_size)
        theirs = DistributedSampler(
            range(n), num_replicas=world_size, rank=rank, shuffle=shuffle, seed=11, drop_last=drop_last
        )
        for epoch in (0, 3):
            ours.set_epoch(epoch)
            theirs.set_epoch(epoch)
            keys = list(ours)
            assert keys == [(epoch, i) for i in theirs] and len(ours) == len(theirs)
            ours.skip(2)
            assert list(ours) == keys[2:] and len(ours) == len(keys) - 2
            ours.set_epoch(epoch)
            assert list(ours) == keys, "set_epoch starts the epoch from its beginning"


def test_resumed_loader_continues_the_epoch(shards):
    dataset = ShardDataset([shards], seed=1, verify=False)
    loader = make_loader(dataset, batch_size=2, shuffle=True, num_workers=0, seed=1, drop_last=True)
    loader.sampler.set_epoch(4)
    full = list(loader)
    resumed = make_loader(dataset, batch_size=2, shuffle=True, num_workers=0, seed=1, drop_last=True)
    resumed.sampler.set_epoch(4)
    resumed.sampler.skip(1 * 2)  # one batch done
    rest = list(resumed)
    assert len(resumed) == 2 and len(rest) == 2
    for a, b in zip(full[1:], rest, strict=True):
        assert torch.equal(a.index, b.index) and torch.equal(a.target_aug, b.target_aug)


def test_batch_moves_and_pins_as_the_loader_does(shards, monkeypatch):
    dataset = ShardDataset([shards], seed=0, verify=False)
    batch = collate([dataset[0], dataset[1]])
    moved = batch.to("cpu")
    assert isinstance(moved, TrainBatch) and torch.equal(moved.line_keysets, batch.line_keysets)
    # DataLoader(pin_memory=True) calls the batch's pin_memory(); page-locking needs an accelerator,
    # so pinning a tensor is replaced by a marked copy here.
    monkeypatch.setattr(torch.Tensor, "pin_memory", lambda self, *args: self.clone().requires_grad_(False))
    pinned = loader_pin_memory(batch)
    assert isinstance(pinned, TrainBatch) and torch.equal(pinned.target, batch.target)
    assert pinned.target.data_ptr() != batch.target.data_ptr()
    without = replace(dataset[0], depth=None)
    assert collate([without]).to("cpu").depth is None
    with pytest.raises(ValueError, match="with depth"):
        collate([dataset[1], without])


def test_a_shard_with_one_flipped_byte_is_refused_by_name(shards):
    path = shard_paths(shards)[1]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError) as err:
        ShardDataset([shards], seed=0)
    message = str(err.value)
    assert str(path) in message and "sha256" in message and "\n" not in message


@pytest.mark.slow
def test_foreign_inconsistent_and_empty_folders_are_refused(shards, make_raw_root, tmp_path):
    with pytest.raises(DatasetError, match="no shard folders"):
        ShardDataset([], seed=0)
    with pytest.raises(DatasetError, match="no manifest"):
        ShardDataset([tmp_path], seed=0)
    with pytest.raises(DatasetError, match="hold the same dataset"):
        ShardDataset([shards, shards], seed=0, verify=False)
    # Another schema (checked when the shard is opened, also without re-hashing).
    foreign = tmp_path / "foreign"
    shutil.copytree(shards, foreign)
    with h5py.File(shard_paths(foreign)[0], "r+") as f:
        f.attrs["schema_version"] = 2
    with pytest.raises(DatasetError, match="schema 2"):
        ShardDataset([foreign], seed=0, verify=False)
    # Folders with and without depth do not batch together.
    rgb_only = build(make_raw_root(TWO_SCENES), tmp_path / "rgb")
    assert not ShardDataset([rgb_only], seed=0).has_depth
    assert ShardDataset([rgb_only], seed=0, augment=False)[0].depth is None
    with pytest.raises(DatasetError, match="with and without depth"):
        ShardDataset([shards, rgb_only], seed=0, verify=False)
    # A manifest without shards.
    empty = tmp_path / "empty"
    empty.mkdir()
    manifest = json.loads((shards / "manifest.json").read_text())
    (empty / "manifest.json").write_text(json.dumps({**manifest, "shards": []}))
    with pytest.raises(DatasetError, match="no shards"):
        ShardDataset([empty], seed=0, verify=False)
    with pytest.raises(DatasetError, match="seed"):
        ShardDataset([shards], seed=-1)


@pytest.mark.slow
def test_sample_images_are_the_bytes_over_255_and_the_inputs_their_jitter_exactly(shards):
    """Originals = uint8 / 255 exactly, jittered inputs = `jitter` of those; collated batches are contiguous NCHW."""
    dataset = ShardDataset([shards], seed=0, verify=False)
    names = ("target", "source_before", "source_after")
    seen_jitter = False
    for epoch in range(3):
        for index in range(len(dataset)):
            sample = dataset[(epoch, index)]
            augmentation = Augmentation.draw(dataset.generator(epoch, index), dataset.augment_config)
            raw = ShardReader(shard_paths(shards)[index // 3]).sample(index % 3)
            raw = hflip_sample(raw, dataset.augment_config.flip_cx) if augmentation.flip else raw
            frames = np.stack([getattr(raw, name) for name in names]).astype(np.float32) / np.float32(255.0)
            inputs = frames if augmentation.jitter is None else jitter(frames, augmentation.jitter)
            seen_jitter |= augmentation.jitter is not None
            for i, name in enumerate(names):
                np.testing.assert_array_equal(getattr(sample, name).permute(1, 2, 0).numpy(), frames[i])
                np.testing.assert_array_equal(getattr(sample, f"{name}_aug").permute(1, 2, 0).numpy(), inputs[i])
    assert seen_jitter
    batch = collate([dataset[i] for i in range(len(dataset))])
    assert all(getattr(batch, name).is_contiguous() for name in IMAGE_FIELDS)


@pytest.mark.slow
def test_a_dataset_at_the_network_size_equals_the_resized_batch_and_jitters_the_small_images(shards):
    """`size=` resizes each sample as `resize_batch` resizes a batch (images, K, key sets, depth
    identical), and the colour jitter is then applied to the resized originals."""
    full = ShardDataset([shards], seed=0, verify=False)
    small = ShardDataset([shards], seed=0, verify=False, size=(96, 64))
    keys = [(epoch, index) for epoch in range(2) for index in range(len(full))]
    resized = resize_batch(collate([full[key] for key in keys]), 96, 64)
    batch = collate([small[key] for key in keys])
    for name in (
        "target",
        "source_before",
        "source_after",
        "K",
        "plane_keysets",
        "line_keysets",
        "depth",
        "flipped",
        "jittered",
    ):
        assert torch.equal(getattr(batch, name), getattr(resized, name)), name
    assert batch.jittered.any()
    for key in keys:
        sample = small[key]
        augmentation = Augmentation.draw(small.generator(*key), small.augment_config)
        if augmentation.jitter is not None:
            frames = torch.stack([sample.target, sample.source_before, sample.source_after]).permute(0, 2, 3, 1)
            inputs = jitter(frames.numpy(), augmentation.jitter)
            np.testing.assert_array_equal(sample.target_aug.permute(1, 2, 0).numpy(), inputs[0])

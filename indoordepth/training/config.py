"""The training configuration: one typed dataclass whose defaults are the paper's (§IV-A, SPEC §2).

Layers, last wins: the defaults here → an optional experiment file (`--config FILE`, YAML or
JSON, e.g. `configs/*.yaml`) → command-line options. The resolved config is saved with every run.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from indoordepth.camera import FLIP_CONVENTIONS, TRAIN_HEIGHT, TRAIN_WIDTH
from indoordepth.machine import available_cpus
from indoordepth.model.losses import LossConfig, default_stage_weights
from indoordepth.model.pose_net import POSE_CHAINS, POSE_INPUT_DOWNSAMPLES, POSE_INPUT_ORDERS
from indoordepth.training.health import COLLAPSE_ACTIONS
from indoordepth.training.keysets import NUM_LINE_SETS, NUM_PLANE_SETS


COMPILE_MODES = ("off", "loss", "all")
LR_SCHEDULES = ("step", "cosine")


class ConfigError(ValueError):
    """A configuration value or file that cannot be used."""


@dataclass(frozen=True)
class TrainConfig:
    """Every knob of a training run; the defaults reproduce the paper's IndoorDepth model."""

    # Data: shard folders written by `indoor-prep build-shards` (each with its manifest.json).
    shards: tuple[str, ...] = ()
    val_shards: tuple[str, ...] = ()  # validation folders with depth (--with-depth); default: none
    verify_shards: bool = True  # re-hash every shard against its manifest before training
    image_width: int = TRAIN_WIDTH  # network resolution; shards are 320×256, smaller sizes resize on the fly
    image_height: int = TRAIN_HEIGHT
    augment: bool = True  # colour jitter and horizontal flip, p = 0.5 each
    # cx of a flipped sample. "pixel": W − 1 − cx, exact for the array flip with pixel centres at
    # integer columns, the geometry's convention; "authors": W − cx, their code's, one pixel off.
    flip_cx: str = "pixel"
    num_plane_sets: int = NUM_PLANE_SETS
    num_line_sets: int = NUM_LINE_SETS

    # Model.
    num_layers: int = 18  # ResNet depth of both encoders
    residual_blocks: int = 2  # residual pose blocks n (the paper: 2)
    pose_chain: str = "rewarp"  # the authors' re-warping, or "compose" (one resampling)
    # "temporal": frames enter the pose encoder in time order, a source before the target's pose is
    # inverted (the authors', Monodepth2); "target-first": always cat(target, source), never inverted.
    pose_input_order: str = "temporal"
    pose_input_downsample: int = 1  # frame pairs averaged over k×k pixels before the pose encoder (the paper: 1)
    encoder_weights: str | None = None  # torchvision ImageNet resnet state dict (.pth); None = random init
    init_from: str | None = None  # export or training checkpoint whose networks start the run (fine-tuning)

    # Loss (eq. 21).
    ssim_k: float = 5.0
    alpha: float = 0.85
    stage_weights: tuple[float, ...] | None = None  # None = (0, 1, …, 1): no loss on the initial pose
    min_reprojection: bool = False
    automask: bool = False
    smoothness_weight: float = 0.2
    plane_weight: float = 2.0
    line_weight: float = 0.5

    # Optimisation.
    batch_size: int = 16
    epochs: int = 30
    lr: float = 1e-4
    lr_schedule: str = "step"  # step: ×lr_decay after each of lr_decay_epochs (the paper); cosine: lr → lr·lr_decay
    lr_decay_epochs: tuple[int, ...] = (20,)  # ×lr_decay after each
    lr_decay: float = 0.1
    lr_warmup_steps: int = 0  # linear warm-up from lr/lr_warmup_steps (the paper: none)
    grad_clip: float | None = None  # max global grad norm; None = no clipping (the paper)

    # Runtime.
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    amp: str = "auto"  # auto (bf16 where supported, else fp16 on CUDA; off on CPU) | bf16 | fp16 | off
    channels_last: bool = True  # on CUDA (on the CPU it measured no faster here and changes rounding)
    compile: str = "off"  # off | loss (the photometric error map, ≈ 0.93× CPU step) | all (the whole objective)
    workers: int = field(default_factory=lambda: min(4, available_cpus()))  # DataLoader workers, ≤ the CPUs
    log_every: int = 50  # steps between metrics.jsonl lines
    checkpoint_every: int = 1000  # steps between last.pt writes (and at each epoch end)
    val_every: int = 0  # steps between validations; 0 = at each epoch end only
    val_samples: int = 64  # validation images per validation (the first ones of the validation shards)
    max_steps: int | None = None  # stop after this many optimiser steps
    time_limit: float | None = None  # stop (with a checkpoint) after this many seconds
    max_nonfinite: int = 10  # consecutive non-finite losses that stop the run
    on_collapse: str = "warn"  # a sign of scale collapse (training/health.py): warn, or stop with a checkpoint

    def __post_init__(self) -> None:
        for name in ("shards", "val_shards", "lr_decay_epochs"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.stage_weights is not None:
            object.__setattr__(self, "stage_weights", tuple(float(w) for w in self.stage_weights))
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first value out of range."""
        checks = [
            (self.image_width > 0 and self.image_width % 32 == 0, "image_width must be a positive multiple of 32"),
            (self.image_height > 0 and self.image_height % 32 == 0, "image_height must be a positive multiple of 32"),
            (self.num_layers in (18, 34, 50), "num_layers must be 18, 34 or 50"),
            (self.residual_blocks in (0, 1, 2, 3), "residual_blocks must be 0, 1, 2 or 3"),
            (self.pose_chain in POSE_CHAINS, f"pose_chain must be one of {POSE_CHAINS}"),
            (self.pose_input_order in POSE_INPUT_ORDERS, f"pose_input_order must be one of {POSE_INPUT_ORDERS}"),
            (self.pose_input_downsample in POSE_INPUT_DOWNSAMPLES,
             f"pose_input_downsample must be one of {POSE_INPUT_DOWNSAMPLES}"),
            (self.flip_cx in FLIP_CONVENTIONS, f"flip_cx must be one of {FLIP_CONVENTIONS}"),
            (self.batch_size >= 1, "batch_size must be >= 1"),
            (self.epochs >= 1, "epochs must be >= 1"),
            (0 < self.lr < float("inf"), "lr must be a finite number > 0"),
            (0 < self.lr_decay <= 1, "lr_decay must be in (0, 1]"),
            (self.lr_schedule in LR_SCHEDULES, f"lr_schedule must be one of {LR_SCHEDULES}"),
            (self.lr_warmup_steps >= 0, "lr_warmup_steps must be >= 0"),
            (all(e >= 1 for e in self.lr_decay_epochs), "lr_decay_epochs must be >= 1"),
            (self.grad_clip is None or self.grad_clip > 0, "grad_clip must be > 0"),
            (self.amp in ("auto", "bf16", "fp16", "off"), "amp must be auto, bf16, fp16 or off"),
            (self.compile in COMPILE_MODES, f"compile must be one of {COMPILE_MODES}"),
            (self.workers >= 0, "workers must be >= 0"),
            (self.log_every >= 1, "log_every must be >= 1"),
            (self.checkpoint_every >= 1, "checkpoint_every must be >= 1"),
            (self.val_every >= 0, "val_every must be >= 0"),
            (self.val_samples >= 1, "val_samples must be >= 1"),
            (self.max_steps is None or self.max_steps >= 1, "max_steps must be >= 1"),
            (self.time_limit is None or self.time_limit > 0, "time_limit must be > 0"),
            (self.max_nonfinite >= 1, "max_nonfinite must be >= 1"),
            (self.on_collapse in COLLAPSE_ACTIONS, f"on_collapse must be one of {COLLAPSE_ACTIONS}"),
            (self.num_plane_sets >= 1 and self.num_line_sets >= 1, "num_plane_sets and num_line_sets must be >= 1"),
            (self.device == "auto" or self.device == "cpu" or self.device.startswith("cuda"),
             "device must be auto, cpu, cuda or cuda:N"),
        ]
        for ok, message in checks:
            if not ok:
                name = message.split(" ", 1)[0]  # each message starts with the field it checks
                raise ConfigError(f"{message}, got {getattr(self, name, '?')!r}")
        if self.stage_weights is not None and len(self.stage_weights) != self.residual_blocks + 1:
            raise ConfigError(f"stage_weights needs {self.residual_blocks + 1} weights (1 + residual_blocks), "
                              f"got {list(self.stage_weights)}")
        try:
            self.loss_config()
        except ValueError as err:
            raise ConfigError(str(err)) from err

    def loss_config(self) -> LossConfig:
        weights = self.stage_weights if self.stage_weights is not None else default_stage_weights(self.residual_blocks)
        return LossConfig(ssim_k=self.ssim_k, alpha=self.alpha, stage_weights=tuple(weights),
                          min_reprojection=self.min_reprojection, automask=self.automask,
                          smoothness_weight=self.smoothness_weight, plane_weight=self.plane_weight,
                          line_weight=self.line_weight)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tuples as lists); `stage_weights` resolved."""
        values = dataclasses.asdict(self)
        values["stage_weights"] = list(self.loss_config().stage_weights)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}

    def replace(self, **changes: Any) -> "TrainConfig":
        return dataclasses.replace(self, **changes)


FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}


def read_config_file(path: Path) -> dict[str, Any]:
    """Values of a YAML or JSON experiment file, checked against the TrainConfig fields."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read config ({err.strerror or err})") from err
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml

            values = yaml.safe_load(text) or {}
        else:
            values = json.loads(text)
    except Exception as err:  # yaml.YAMLError or json.JSONDecodeError: both are user mistakes
        raise ConfigError(f"{path}: not valid {'YAML' if path.suffix in ('.yaml', '.yml') else 'JSON'} ({err})") from err
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: a config file must hold a mapping of option: value")
    unknown = sorted(set(values) - FIELDS)
    if unknown:
        raise ConfigError(f"{path}: unknown option(s) {', '.join(unknown)}")
    return values


def resolve_config(file: Path | None = None, overrides: dict[str, Any] | None = None,
                   base: TrainConfig | None = None) -> TrainConfig:
    """defaults (or `base`) → file → overrides (None values in overrides mean "not given")."""
    values = dataclasses.asdict(base) if base is not None else {}
    if file is not None:
        values.update(read_config_file(file))
    values.update({k: v for k, v in (overrides or {}).items() if v is not None})
    try:
        return TrainConfig(**values)
    except TypeError as err:
        raise ConfigError(str(err)) from err


def config_from_dict(values: dict[str, Any]) -> TrainConfig:
    """The config saved in a run folder or checkpoint."""
    known = {k: v for k, v in values.items() if k in FIELDS}
    # Saved before the option existed: those pose nets were trained with the target first.
    known.setdefault("pose_input_order", "target-first")
    if isinstance(known.get("compile"), bool):  # saved when --compile compiled the whole objective or nothing
        known["compile"] = "all" if known["compile"] else "off"
    return TrainConfig(**known)



"""The training configuration: one typed dataclass per concern, whose defaults are the paper's (§IV-A).

`TrainConfig` nests data / model / loss / optimisation / runtime; each field declares its own
command-line option (`indoordepth/options.py`), from which `indoor-train`'s options are generated.
Layers, last wins: the defaults here → an optional experiment file (`--config FILE`, YAML or JSON,
e.g. `configs/*.yaml`, flat `field: value` or nested by section) → command-line options. The
resolved config is saved with every run; configs saved flat by older versions still load.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from indoordepth.camera import FLIP_CONVENTIONS, TRAIN_HEIGHT, TRAIN_WIDTH
from indoordepth.errors import IndoorDepthError
from indoordepth.machine import DEVICE_HELP, available_cpus
from indoordepth.model.depth_net import DISPARITY_EPS
from indoordepth.model.losses import LossConfig, default_stage_weights
from indoordepth.model.pose_net import (
    POSE_INPUT_DOWNSAMPLES,
    POSE_INPUT_ORDERS,
    POSE_OUTPUT_SCALE,
    RESIDUAL_BLOCK_CHOICES,
)
from indoordepth.model.resnet import RESNET_DEPTHS
from indoordepth.model.view_synthesis import POSE_CHAINS
from indoordepth.network_size import network_size_problem, parse_size
from indoordepth.options import Option, field_option, flag_of, option, read_options_file, section_fields, typed_value

# The choices of options whose modules sit above this one (training/), declared here so that
# reading a config (as inference does) loads nothing of training.
AMP_MODES = ("auto", "bf16", "fp16", "off")
# torch.compile: nothing; the photometric error map (SSIM′'s pooling and element-wise maps fused);
# the whole objective.
COMPILE_MODES = ("off", "loss", "all")
LR_SCHEDULES = ("step", "cosine")
COLLAPSE_ACTIONS = ("warn", "stop")
# --initial-depth D sets the DepthNet's output bias to 1/2D (DepthNet.start_flat), a disparity 1/D at the
# image centre and a depth 1/(1/D + DISPARITY_EPS): beyond 1e5 m that is more than 1 % short of D (a run
# asked for 1e30 starts from 1e7); below 1e-4 m the bias (5000) nears float16's largest number (65504),
# which AMP's fp16 decoder output cannot exceed, and its square the float32 range in the disparity.
MIN_INITIAL_DEPTH = 1e-4
MAX_INITIAL_DEPTH = float(round(0.01 / DISPARITY_EPS))
# Key sets drawn per sample (training/keysets.py): planes of 4 points, lines of 3.
NUM_PLANE_SETS = 512
NUM_LINE_SETS = 128

if TYPE_CHECKING:
    from _typeshed import DataclassInstance


class ConfigError(IndoorDepthError):
    """A configuration value or file that cannot be used."""


def _choice_error(f: dataclasses.Field, value: Any) -> str | None:
    """The message for a `value` of field `f` outside its option's choices; None if it has none or is one."""
    spec = field_option(f)
    if spec is None or spec.choices is None or value in spec.choices:
        return None
    return f"{f.name} must be one of {tuple(spec.choices)}, got {value!r}"


def _check(checks: list[tuple[bool, str]], section: DataclassInstance) -> None:
    """Raise ConfigError for a field outside its option's choices, then for the first failed check;
    each check's message starts with the field it checks."""
    for f in dataclasses.fields(section):
        message = _choice_error(f, getattr(section, f.name))
        if message is not None:
            raise ConfigError(message)
    for ok, message in checks:
        if not ok:
            name = message.split(" ", 1)[0]
            raise ConfigError(f"{message}, got {getattr(section, name, '?')!r}")


def check_image_size(width: int, height: int) -> None:
    """ConfigError in one line, naming --image-size and the smallest size, unless the networks take W×H
    images (`network_size.network_size_problem`); for every command that sets a network size."""
    problem = network_size_problem(width, height)
    if problem is not None:
        raise ConfigError(f"{flag('image_width')} {problem}")


@dataclass(frozen=True)
class DataConfig:
    """The shards (folders written by `indoor-prep build-shards`) and how samples are drawn from them."""

    shards: tuple[str, ...] = option((), help="build-shards OUT_DIRs to train on", flag="SHARD_DIR", path=True)
    val_shards: tuple[str, ...] = option(
        (),
        help="validation shard folders built --with-depth",
        metavar="DIR",
        default_text="the training shards if they carry depth",
        path=True,
    )
    verify_shards: bool = option(
        True, help="skip re-hashing the shards against their manifests at start (default: verify)", resumable=True
    )
    image_width: int = option(
        TRAIN_WIDTH,
        help="network resolution; smaller than the shards' 320x256 resizes on the fly",
        flag="--image-size",
        metavar="WxH",
        parse=parse_size,
        sets=("image_width", "image_height"),
        default_text=f"{TRAIN_WIDTH}x{TRAIN_HEIGHT}",
    )
    image_height: int = option(TRAIN_HEIGHT, help="network height (set with --image-size)", flag="")
    augment: bool = option(True, help="no colour jitter or flip (default: both, p = 0.5)")
    # "pixel": W − 1 − cx, exact for the array flip with pixel centres at integer columns, the
    # geometry's convention; "authors": W − cx, their code's, one pixel off.
    flip_cx: str = option(
        "pixel",
        help="cx of a flipped sample: pixel = W − 1 − cx, exact for the array flip; "
        "authors = W − cx, their code's, one pixel off",
        choices=FLIP_CONVENTIONS,
    )
    num_plane_sets: int = option(NUM_PLANE_SETS, help="plane key sets drawn per sample")
    num_line_sets: int = option(NUM_LINE_SETS, help="line key sets drawn per sample")

    def __post_init__(self) -> None:
        check_image_size(self.image_width, self.image_height)
        _check(
            [
                (self.num_plane_sets >= 1, "num_plane_sets must be >= 1"),
                (self.num_line_sets >= 1, "num_line_sets must be >= 1"),
            ],
            self,
        )


@dataclass(frozen=True)
class ModelConfig:
    """DepthNet and PoseNet (Tables IV–VI ablations) and where their weights start from."""

    num_layers: int = option(
        18, help="ResNet depth of both encoders", choices=RESNET_DEPTHS, networks=("depth_net", "pose_net")
    )
    residual_blocks: int = option(
        2, help="residual pose blocks n", choices=RESIDUAL_BLOCK_CHOICES, networks=("pose_net",)
    )
    pose_chain: str = option(
        "rewarp", help="rewarp: the authors' re-warping; compose: T0·T1·T2, one resampling", choices=POSE_CHAINS
    )
    # "temporal": frames enter the pose encoder in time order, a source before the target's pose is
    # inverted (the authors', Monodepth2); "target-first": always cat(target, source), never inverted.
    pose_input_order: str = option(
        "temporal",
        help="temporal: frames in time order, the pose of a source before "
        "the target inverted (the authors'); target-first: always (target, source)",
        choices=POSE_INPUT_ORDERS,
        networks=("pose_net",),
    )
    pose_input_downsample: int = option(
        1,
        help="average the frame pairs over k×k pixels before the pose encoder "
        "(2: its work ÷ 4; the warps stay at full resolution)",
        choices=POSE_INPUT_DOWNSAMPLES,
    )
    pose_rotation_scale: float = option(
        POSE_OUTPUT_SCALE,
        help="scale of the pose heads' rotation output, radians (Monodepth2's)",
        networks=("pose_net",),
    )
    pose_translation_scale: float = option(
        POSE_OUTPUT_SCALE,
        help="scale of the pose heads' translation output "
        "(Monodepth2's; larger reaches a scene's step in fewer updates)",
        networks=("pose_net",),
    )
    pose_unflip: bool = option(
        False,
        help="the pose network sees flipped samples mirrored back and mirrors its "
        "transform (flip-equivariant pose; default: it sees the flipped frames, as the authors')",
    )
    initial_depth: float | None = option(
        None,
        help="start the DepthNet at the same near-flat depth at every seed, D metres at the image "
        "centre (its output conv's weights 0, bias (0, 0, 1/2D))",
        metavar="D",
        default_text="random, as the authors",
    )
    encoder_weights: str | None = option(
        None,
        help="torchvision ImageNet ResNet state dict (.pth), or the authors' encoder.pth, for both encoders",
        metavar="PATH",
        path=True,
    )
    init_from: str | None = option(
        None,
        help="start from every network in this export (indoor-train export or "
        "import-authors) or training checkpoint; a new run, not a resume",
        metavar="MODEL.pt",
        path=True,
    )

    def __post_init__(self) -> None:
        _check(
            [
                (0 < self.pose_rotation_scale < math.inf, "pose_rotation_scale must be a finite number > 0"),
                (0 < self.pose_translation_scale < math.inf, "pose_translation_scale must be a finite number > 0"),
                (
                    self.initial_depth is None or MIN_INITIAL_DEPTH <= self.initial_depth <= MAX_INITIAL_DEPTH,
                    f"initial_depth must be in [{MIN_INITIAL_DEPTH:g}, {MAX_INITIAL_DEPTH:g}] metres, the depths "
                    f"the DepthNet's output (disparity + {DISPARITY_EPS:g}) and half precision can start from",
                ),
            ],
            self,
        )


@dataclass(frozen=True)
class OptimConfig:
    """Adam and its learning-rate schedule (`training/schedule.py`)."""

    batch_size: int = option(16, help="samples per step and rank")
    epochs: int = option(30, help="epochs", resumable=True)
    lr: float = option(1e-4, help="Adam learning rate")
    pose_lr: float | None = option(
        None,
        help="Adam learning rate of the pose network (the schedule and warm-up scale it like --lr)",
        default_text="--lr",
    )
    lr_schedule: str = option(
        "step",
        help="step: lr ×= --lr-decay after each of --lr-decay-epochs (the paper); "
        "cosine: from lr down to lr × --lr-decay over the run's steps (--max-steps, else every "
        "epoch; a resume with another --max-steps reshapes the rest of the curve)",
        choices=LR_SCHEDULES,
    )
    lr_decay_epochs: tuple[int, ...] = option((20,), help="epochs after which lr ×= --lr-decay")
    lr_decay: float = option(0.1, help="learning-rate decay factor")
    lr_warmup_steps: int = option(0, help="linear learning-rate warm-up over this many steps")
    grad_clip: float | None = option(None, help="clip the global gradient norm", default_text="no clipping")

    def __post_init__(self) -> None:
        _check(
            [
                (self.batch_size >= 1, "batch_size must be >= 1"),
                (self.epochs >= 1, "epochs must be >= 1"),
                (0 < self.lr < math.inf, "lr must be a finite number > 0"),
                (self.pose_lr is None or 0 < self.pose_lr < math.inf, "pose_lr must be a finite number > 0"),
                (0 < self.lr_decay <= 1, "lr_decay must be in (0, 1]"),
                (self.lr_warmup_steps >= 0, "lr_warmup_steps must be >= 0"),
                (all(e >= 1 for e in self.lr_decay_epochs), "lr_decay_epochs must be >= 1"),
                (self.grad_clip is None or 0 < self.grad_clip < math.inf, "grad_clip must be a finite number > 0"),
            ],
            self,
        )


MAX_SEED = 2**64  # torch.manual_seed takes 64-bit seeds


@dataclass(frozen=True)
class RuntimeConfig:
    """Where and how a run executes, and when it logs, checkpoints, validates and stops."""

    seed: int = option(0, help="run seed (model init, shuffle, augmentation, key sets)")
    device: str = option("auto", help=DEVICE_HELP, resumable=True)
    amp: str = option(
        "auto",
        help="mixed precision: auto = bf16 (fp16 + grad scaler without bf16) on CUDA, off on CPU",
        choices=AMP_MODES,
    )
    # On the CPU channels_last measured no faster here and changes rounding: CUDA only.
    channels_last: bool = option(True, help="keep NCHW on CUDA (default: channels_last)")
    compile: str = option(
        "off",
        help="torch.compile: 'loss' the photometric error map (CPU step ≈ 0.93×, ~1 min "
        "to compile), 'all' (or --compile alone) the whole objective",
        choices=COMPILE_MODES,
        const="all",
        resumable=True,
    )
    workers: int = option(
        help="DataLoader worker processes",
        factory=lambda: min(4, available_cpus()),
        default_text="4, at most one per available CPU",
        resumable=True,
    )
    log_every: int = option(50, help="steps between metrics.jsonl lines", resumable=True)
    checkpoint_every: int = option(1000, help="steps between checkpoints (also at each epoch end)", resumable=True)
    keep_checkpoints: bool = option(
        False,
        help="also keep every --checkpoint-every checkpoint as checkpoints/step_NNNNNNN.pt (default: only last.pt)",
        resumable=True,
    )
    val_every: int = option(0, help="steps between validations (0: at each epoch end)", resumable=True)
    val_samples: int = option(64, help="validation images per validation", resumable=True)
    max_steps: int | None = option(
        None, help="stop after this many steps (a checkpoint is written)", default_text="every epoch", resumable=True
    )
    time_limit: float | None = option(
        None, help="stop after this many seconds (a checkpoint is written)", default_text="none", resumable=True
    )
    max_nonfinite: int = option(10, help="consecutive non-finite losses that stop the run")
    on_collapse: str = option(
        "warn",
        help="a sign of scale collapse (depth or pose scale running away, degenerate "
        "views; logged on every --log-every step): warn, or stop with a checkpoint",
        choices=COLLAPSE_ACTIONS,
        resumable=True,
    )

    def __post_init__(self) -> None:
        _check(
            [
                (0 <= self.seed < MAX_SEED, f"seed must be in [0, {MAX_SEED - 1}] (what torch.manual_seed takes)"),
                (
                    self.device in ("auto", "cpu") or self.device.startswith("cuda"),
                    "device must be auto, cpu, cuda or cuda:N",
                ),
                (self.workers >= 0, "workers must be >= 0"),
                (self.log_every >= 1, "log_every must be >= 1"),
                (self.checkpoint_every >= 1, "checkpoint_every must be >= 1"),
                (self.val_every >= 0, "val_every must be >= 0"),
                (self.val_samples >= 1, "val_samples must be >= 1"),
                (self.max_steps is None or self.max_steps >= 1, "max_steps must be >= 1"),
                (self.time_limit is None or self.time_limit > 0, "time_limit must be > 0"),
                (self.max_nonfinite >= 1, "max_nonfinite must be >= 1"),
            ],
            self,
        )


SECTIONS: dict[str, type] = {
    "data": DataConfig,
    "model": ModelConfig,
    "loss": LossConfig,
    "optim": OptimConfig,
    "runtime": RuntimeConfig,
}
# Field name → (section name, dataclass field); a name declared twice is an error at import.
FIELDS: dict[str, tuple[str, dataclasses.Field]] = section_fields(SECTIONS)


def _option(f: dataclasses.Field) -> Option:
    spec = field_option(f)
    assert spec is not None, f"config field {f.name} has no option()"
    return spec


# Options that may change when resuming (`Option.resumable`); the others only with the run's own value.
RESUMABLE = frozenset(name for name, (_, f) in FIELDS.items() if _option(f).resumable)


def network_options(network: str) -> tuple[str, ...]:
    """The options that decide what `network`'s ("depth_net", "pose_net") weights mean (`Option.networks`)."""
    return tuple(name for name, (_, f) in FIELDS.items() if network in _option(f).networks)


@dataclass(frozen=True)
class TrainConfig:
    """Every knob of a training run, by concern; the defaults reproduce the paper's IndoorDepth model."""

    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
    runtime: RuntimeConfig = dataclasses.field(default_factory=RuntimeConfig)

    def __post_init__(self) -> None:
        stages = self.model.residual_blocks + 1
        if len(self.loss.stage_weights) != stages:
            authors = ",".join(f"{w:g}" for w in default_stage_weights(self.model.residual_blocks))
            weights, blocks = flag("stage_weights"), flag("residual_blocks")
            raise ConfigError(
                f"stage_weights needs {stages} weights (1 + residual_blocks), "
                f"got {list(self.loss.stage_weights)}; give {weights} (the authors' for "
                f"{blocks} {self.model.residual_blocks}: {weights} {authors})"
            )

    @classmethod
    def of(cls, **values: Any) -> TrainConfig:
        """A config from flat `field=value` pairs, each checked for its type; `stage_weights`, when not
        given, follows `residual_blocks` (the authors' (0, 1, …, 1))."""
        unknown = sorted(set(values) - FIELDS.keys())
        if unknown:
            raise ConfigError(f"unknown option(s) {', '.join(unknown)}")
        values = {name: field_value(name, value) for name, value in values.items()}
        if "stage_weights" not in values:
            values["stage_weights"] = default_stage_weights(values.get("residual_blocks", ModelConfig.residual_blocks))
        sections: dict[str, dict[str, Any]] = {section: {} for section in SECTIONS}
        for name, value in values.items():
            sections[FIELDS[name][0]][name] = value
        try:
            return cls(**{section: SECTIONS[section](**kwargs) for section, kwargs in sections.items()})
        except ConfigError:
            raise
        except ValueError as err:  # LossConfig's own checks
            raise ConfigError(str(err)) from err

    def flat(self) -> dict[str, Any]:
        """Every field by its name, as `of` takes them."""
        return {name: getattr(getattr(self, section), name) for name, (section, _) in FIELDS.items()}

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with flat `field=value` changes."""
        return TrainConfig.of(**{**self.flat(), **changes})

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values by section (tuples as lists)."""
        return {
            section: {
                k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(getattr(self, section)).items()
            }
            for section in SECTIONS
        }


def flag(name: str) -> str:
    """The command-line spelling of config field `name` (e.g. image_height → --image-size)."""
    for _, f in FIELDS.values():
        spec = field_option(f)
        if spec is not None and name in spec.sets:
            return flag_of(f)
    return flag_of(FIELDS[name][1])


def field_value(name: str, value: Any) -> Any:
    """`value` as field `name`'s type (`options.typed_value`), or ConfigError naming the field."""
    try:
        return typed_value(FIELDS[name][1], value)
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _flatten(values: dict[str, Any]) -> dict[str, Any]:
    """Nested `{section: {field: value}}` (as saved) or flat `{field: value}` → flat."""
    flat = {k: v for k, v in values.items() if k not in SECTIONS or not isinstance(v, dict)}
    for section in SECTIONS:
        if isinstance(values.get(section), dict):
            flat.update(values[section])
    return flat


def read_config_file(path: Path) -> dict[str, Any]:
    """The flat values of a YAML or JSON experiment file, checked against the config's fields
    (`options.read_options_file`)."""
    return read_options_file(path, SECTIONS, FIELDS, ConfigError)


# Fields that name files or folders (`Option.path`): recorded absolute, so that a run resumes from any folder.
PATH_FIELDS = frozenset(name for name, (_, f) in FIELDS.items() if _option(f).path)


def absolute_path_value(name: str, value: Any) -> Any:
    """A path field's value made absolute (from the current folder); other fields' as they are."""
    if name not in PATH_FIELDS or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return tuple(str(Path(v).absolute()) for v in value)
    return str(Path(value).absolute())


def resolve_config(
    file: Path | None = None, overrides: dict[str, Any] | None = None, base: TrainConfig | None = None
) -> TrainConfig:
    """defaults (or `base`) → file → flat overrides (None values in overrides mean "not given").

    The paths an override gives are made absolute from the current folder, a file's from the file's
    folder. A check that fails on a value of the file (and not of an override) names the file.
    """
    from_file = read_config_file(file) if file is not None else {}
    given_here = {k: v for k, v in (overrides or {}).items() if v is not None}
    values = base.flat() if base is not None else {}
    values.update({name: absolute_path_value(name, value) for name, value in {**from_file, **given_here}.items()})
    try:
        return TrainConfig.of(**values)
    except ConfigError as err:
        checked = str(err).split(" ", 1)[0]  # each check's message starts with its field, or its flag
        if any(checked in (name, flag(name)) for name in from_file.keys() - given_here.keys()):
            raise ConfigError(f"{file}: {err}") from err
        raise


def config_from_dict(values: dict[str, Any]) -> TrainConfig:
    """The config saved in a run folder or checkpoint, nested or (older versions) flat."""
    known = {k: v for k, v in _flatten(values).items() if k in FIELDS}
    # Saved before the option existed: those pose nets were trained with the target first.
    known.setdefault("pose_input_order", "target-first")
    if isinstance(known.get("compile"), bool):  # saved when --compile compiled the whole objective or nothing
        known["compile"] = "all" if known["compile"] else "off"
    return TrainConfig.of(**known)

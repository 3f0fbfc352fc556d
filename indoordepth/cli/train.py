"""`indoor-train`: train IndoorDepth on shards, resume a run, or export its depth model.

    indoor-train SHARD_DIR... [--run RUN] [options]     train (defaults: the paper's model)
    indoor-train SHARD_DIR... --init-from MODEL.pt      fine-tune: start from an export's or checkpoint's networks
    indoor-train --resume RUN [--max-steps N ...]       continue a run exactly where it stopped
    indoor-train export RUN OUT.pt                      depth net + config, for indoor-eval/predict
    indoor-train import-authors FOLDER OUT.pt           the authors' save_model folder (encoder.pth, depth.pth,
                                                        pose_*.pth) as an export, for indoor-eval/predict/--init-from
    torchrun --nproc_per_node 8 -m indoordepth.cli.train SHARD_DIR...   several GPUs (DDP)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from indoordepth.camera import FLIP_CONVENTIONS
from indoordepth.cli.args import error_line
from indoordepth.pipeline.manifest import ManifestError
from indoordepth.pipeline.shards import ShardFormatError
from indoordepth.provenance import WriteError
from indoordepth.training.authors import import_authors
from indoordepth.training.checkpoint import (CheckpointError, checkpoint_config, export_depth_model, load,
                                             run_checkpoint_path)
from indoordepth.training.config import COMPILE_MODES, LR_SCHEDULES, ConfigError, TrainConfig, read_config_file, resolve_config
from indoordepth.training.dataset import DatasetError
from indoordepth.training.health import COLLAPSE_ACTIONS
from indoordepth.training.trainer import TrainingError, distributed_cleanup, train

USER_ERRORS = (CheckpointError, ConfigError, DatasetError, ManifestError, ShardFormatError, TrainingError, WriteError,
               ValueError)
DEFAULTS = TrainConfig()
# Options that may change when resuming; the others may be given again only with the run's own value.
RESUMABLE = {"max_steps", "time_limit", "workers", "device", "log_every", "checkpoint_every", "val_every",
             "val_samples", "compile", "epochs", "verify_shards", "on_collapse"}
# The command-line spelling of the config fields whose option is not --<field-name>.
FLAGS = {"shards": "SHARD_DIR", "image_width": "--image-size", "image_height": "--image-size",
         "verify_shards": "--no-verify-shards", "augment": "--no-augment", "channels_last": "--no-channels-last"}


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH (e.g. 320x256), got {text!r}") from None
    return w, h


def _default(name: str) -> str:
    value = getattr(DEFAULTS, name)
    if name == "stage_weights" and value is None:
        return "0,1,…,1 (no loss on the initial pose, β = 1)"
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value) or "none"
    return str(value)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="indoor-train", formatter_class=argparse.RawDescriptionHelpFormatter,
                                     description=__doc__)
    add = parser.add_argument

    def option(flag: str, name: str, help_: str, **kwargs: Any) -> None:
        add(flag, dest=name, default=None, help=f"{help_} (default: {_default(name)})", **kwargs)

    add("shards", nargs="*", type=str, metavar="SHARD_DIR", help="build-shards OUT_DIRs to train on")
    add("--run", type=Path, default=None, help="run folder (default: runs/indoordepth-<date>-<time>)")
    add("--resume", type=Path, default=None, metavar="RUN", help="continue the run in RUN from its last checkpoint")
    add("--config", type=Path, default=None, metavar="FILE",
        help="experiment file (YAML or JSON, e.g. configs/indoordepth.yaml); command-line options override it")
    add("--no-progress", action="store_true", help="no progress bar")
    g = parser.add_argument_group("data")
    g.add_argument("--val-shards", dest="val_shards", nargs="+", default=None, metavar="DIR",
                   help="validation shard folders built --with-depth (default: the training shards if they carry depth)")
    g.add_argument("--no-verify-shards", dest="verify_shards", action="store_false", default=None,
                   help="skip re-hashing the shards against their manifests at start (default: verify)")
    g.add_argument("--image-size", type=_size, default=None, metavar="WxH",
                   help=f"network resolution; smaller than the shards' 320x256 resizes on the fly "
                        f"(default: {DEFAULTS.image_width}x{DEFAULTS.image_height})")
    g.add_argument("--no-augment", dest="augment", action="store_false", default=None,
                   help="no colour jitter or flip (default: both, p = 0.5)")
    option("--flip-cx", "flip_cx", "cx of a flipped sample: pixel = W − 1 − cx, exact for the array flip; "
           "authors = W − cx, their code's, one pixel off", choices=FLIP_CONVENTIONS)
    g = parser.add_argument_group("model (Tables IV–VI ablations)")
    option("--num-layers", "num_layers", "ResNet depth of both encoders", type=int, choices=(18, 34, 50))
    option("--residual-blocks", "residual_blocks", "residual pose blocks", type=int, choices=(0, 1, 2, 3))
    option("--pose-chain", "pose_chain", "rewarp: the authors' re-warping; compose: T0·T1·T2, one resampling",
           choices=("rewarp", "compose"))
    option("--pose-input-order", "pose_input_order", "temporal: frames in time order, the pose of a source before "
           "the target inverted (the authors'); target-first: always (target, source)",
           choices=("target-first", "temporal"))
    option("--pose-input-downsample", "pose_input_downsample", "average the frame pairs over k×k pixels before the "
           "pose encoder (2: its work ÷ 4; the warps stay at full resolution)", type=int, choices=(1, 2))
    option("--encoder-weights", "encoder_weights", "torchvision ImageNet ResNet state dict (.pth), or the authors' "
           "encoder.pth, for both encoders", metavar="PATH")
    option("--init-from", "init_from", "start from every network in this export (indoor-train export or import-authors) "
           "or training checkpoint; a new run, not a resume", metavar="MODEL.pt")
    g = parser.add_argument_group("loss (eq. 21)")
    option("--ssim-k", "ssim_k", "k of SSIM′ (1 = plain SSIM)", type=float)
    option("--alpha", "alpha", "SSIM/L1 balance α", type=float)
    option("--stage-weights", "stage_weights", "photometric weight per pose stage, comma-separated", type=_floats)
    g.add_argument("--min-reprojection", dest="min_reprojection", action="store_true", default=None,
                   help="per-pixel minimum over sources (Monodepth2) instead of the sum (default: off, as the authors)")
    g.add_argument("--automask", dest="automask", action="store_true", default=None,
                   help="Monodepth2 auto-masking; needs --min-reprojection (default: off)")
    option("--smoothness-weight", "smoothness_weight", "α_sm", type=float)
    option("--plane-weight", "plane_weight", "α_pc", type=float)
    option("--line-weight", "line_weight", "α_lc", type=float)
    g.add_argument("--no-plane-loss", action="store_true", help="α_pc = 0")
    g.add_argument("--no-line-loss", action="store_true", help="α_lc = 0")
    g = parser.add_argument_group("optimisation")
    option("--batch-size", "batch_size", "samples per step and rank", type=int)
    option("--epochs", "epochs", "epochs", type=int)
    option("--lr", "lr", "Adam learning rate", type=float)
    option("--lr-schedule", "lr_schedule", "step: lr ×= --lr-decay after each of --lr-decay-epochs (the paper); "
           "cosine: from lr down to lr × --lr-decay over the run's steps (--max-steps, else every epoch; a resume "
           "with another --max-steps reshapes the rest of the curve)", choices=LR_SCHEDULES)
    option("--lr-decay-epochs", "lr_decay_epochs", "epochs after which lr ×= --lr-decay", type=_ints)
    option("--lr-decay", "lr_decay", "learning-rate decay factor", type=float)
    option("--lr-warmup-steps", "lr_warmup_steps", "linear learning-rate warm-up over this many steps", type=int)
    option("--grad-clip", "grad_clip", "clip the global gradient norm", type=float)
    g = parser.add_argument_group("runtime")
    option("--seed", "seed", "run seed (model init, shuffle, augmentation, key sets)", type=int)
    option("--device", "device", "auto (CUDA if present), cpu, cuda or cuda:N")
    option("--amp", "amp", "mixed precision: auto = bf16 (fp16 + grad scaler without bf16) on CUDA, off on CPU",
           choices=("auto", "bf16", "fp16", "off"))
    g.add_argument("--no-channels-last", dest="channels_last", action="store_false", default=None,
                   help="keep NCHW on CUDA (default: channels_last)")
    g.add_argument("--compile", dest="compile", nargs="?", const="all", choices=COMPILE_MODES, default=None,
                   help="torch.compile: 'loss' the photometric error map (CPU step ≈ 0.93×, ~1 min to compile), "
                        "'all' (or --compile alone) the whole objective (default: off)")
    option("--workers", "workers", "DataLoader worker processes; by default 4, at most one per available CPU",
           type=int)
    option("--log-every", "log_every", "steps between metrics.jsonl lines", type=int)
    option("--checkpoint-every", "checkpoint_every", "steps between checkpoints (also at each epoch end)", type=int)
    option("--val-every", "val_every", "steps between validations (0: at each epoch end)", type=int)
    option("--val-samples", "val_samples", "validation images per validation", type=int)
    option("--max-steps", "max_steps", "stop after this many steps (a checkpoint is written)", type=int)
    option("--time-limit", "time_limit", "stop after this many seconds (a checkpoint is written)", type=float)
    option("--max-nonfinite", "max_nonfinite", "consecutive non-finite losses that stop the run", type=int)
    option("--on-collapse", "on_collapse", "a sign of scale collapse (depth or pose scale running away, degenerate "
           "views; logged on every --log-every step): warn, or stop with a checkpoint", choices=COLLAPSE_ACTIONS)
    return parser


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    fields = {f.name for f in dataclasses.fields(TrainConfig)} - {"shards"}
    values = {k: v for k, v in vars(args).items() if k in fields and v is not None}
    if args.shards:  # nargs="*": [] when none is given
        values["shards"] = tuple(args.shards)
    if args.image_size is not None:
        values["image_width"], values["image_height"] = args.image_size
    if args.no_plane_loss:
        values["plane_weight"] = 0.0
    if args.no_line_loss:
        values["line_weight"] = 0.0
    return values


def _flag(name: str) -> str:
    """The option that sets config field `name`."""
    return FLAGS.get(name, "--" + name.replace("_", "-"))


def _same_folders(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    return a == b or [Path(p).resolve() for p in a] == [Path(p).resolve() for p in b]


def resume_config(args: argparse.Namespace, overrides: dict[str, Any]) -> TrainConfig:
    """The run's own config with the RESUMABLE options given; any other option must repeat the run's value.

    So the original command with `--resume RUN` added works: `--run RUN`, `--config FILE` and every
    option may be given again unchanged. A real change raises ConfigError naming the option, the
    run's value and the new one.
    """
    if args.run is not None and args.run.resolve() != args.resume.resolve():
        raise ConfigError(f"--run {args.run} and --resume {args.resume} are different folders; a resumed run "
                          "stays in its own folder")
    path = run_checkpoint_path(args.resume)
    recorded = checkpoint_config(load(path), path)
    resumed = resolve_config(args.config, overrides, base=recorded)
    given = sorted(set(overrides) | set(read_config_file(args.config) if args.config is not None else ()))
    for name in given:
        old, new = getattr(recorded, name), getattr(resumed, name)
        if name in RESUMABLE or old == new or (name == "shards" and _same_folders(old, new)):
            continue
        if name in ("image_width", "image_height"):
            old = f"{recorded.image_width}x{recorded.image_height}"
            new = f"{resumed.image_width}x{resumed.image_height}"
        elif name == "shards":
            old, new = " ".join(old), " ".join(new)
        raise ConfigError(f"cannot change {_flag(name)} when resuming {args.resume}: the run has {old}, given {new} "
                          f"(options that may change: {', '.join(sorted(map(_flag, RESUMABLE)))})")
    return resumed


def run_train(args: argparse.Namespace) -> int:
    overrides = _overrides(args)
    if args.resume is not None:
        if args.init_from is not None:
            raise ConfigError("--init-from starts a new run from a model's weights; --resume continues a run: use one")
        config = resume_config(args, overrides)
        run_dir = args.resume
    else:
        config = resolve_config(args.config, overrides)
        run_dir = args.run or Path("runs") / time.strftime("indoordepth-%Y%m%d-%H%M%S")
    summary = train(config, run_dir, resume=args.resume is not None, progress=not args.no_progress)
    return 0 if summary.stopped_by != "signal" else 130


def run_export(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="indoor-train export", description="Write a run's depth net and config "
                                     "(no optimiser, no pose net) to OUT.pt for indoor-eval and indoor-predict.")
    parser.add_argument("run", type=Path, metavar="RUN", help="run folder or training checkpoint")
    parser.add_argument("out", type=Path, metavar="OUT.pt")
    args = parser.parse_args(argv)
    source = run_checkpoint_path(args.run) if args.run.is_dir() else args.run
    export = export_depth_model(source, args.out)
    print(f"exported the depth model of {source} (step {export['step']}) to {args.out}")
    return 0


def run_import_authors(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="indoor-train import-authors", description="Convert a folder written by "
                                     "the authors' save_model (fcntes/IndoorDepth) into an export OUT.pt for "
                                     "indoor-eval, indoor-predict and --init-from. Reads encoder.pth and depth.pth, "
                                     "and pose_encoder.pth, pose_rec.pth, pose.pth, pose_third.pth when present "
                                     "(adam.pth is not needed).")
    parser.add_argument("folder", type=Path, metavar="FOLDER", help="the authors' weights folder (e.g. models/weights_29)")
    parser.add_argument("out", type=Path, metavar="OUT.pt")
    args = parser.parse_args(argv)
    result = import_authors(args.folder, args.out)
    config = result.export["config"]
    what = (f"depth net and pose net ({config['residual_blocks']} residual blocks, {config['pose_input_order']} "
            f"pose input order)" if result.has_pose_net else
            "depth net only (no pose_*.pth files: a depth-only export; --init-from starts only the depth net)")
    print(f"imported the authors' ResNet-{config['num_layers']} {what}, trained at "
          f"{config['image_width']}x{config['image_height']}, from {args.folder} to {args.out}")
    return 0


SUBCOMMANDS = {"export": run_export, "import-authors": run_import_authors}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv[:1] and argv[0] in SUBCOMMANDS else "train"
    try:
        if command in SUBCOMMANDS:
            return SUBCOMMANDS[command](argv[1:])
        return run_train(build_parser().parse_args(argv))
    except USER_ERRORS as err:
        print(f"indoor-train{'' if command == 'train' else ' ' + command}: error: {error_line(err)}", file=sys.stderr)
        return 1
    finally:
        distributed_cleanup()


if __name__ == "__main__":
    sys.exit(main())

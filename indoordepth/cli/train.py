"""`indoor-train`: train IndoorDepth on shards, resume a run, or export its depth model.

    indoor-train SHARD_DIR... [--run RUN] [options]     train (defaults: the paper's model)
    indoor-train --resume RUN [--max-steps N ...]       continue a run exactly where it stopped
    indoor-train export RUN OUT.pt                      depth net + config, for indoor-eval/predict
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

from indoordepth.pipeline.manifest import ManifestError
from indoordepth.pipeline.shards import ShardFormatError
from indoordepth.training.checkpoint import CheckpointError, export_depth_model, load, run_checkpoint_path
from indoordepth.training.config import ConfigError, TrainConfig, config_from_dict, resolve_config
from indoordepth.training.dataset import DatasetError
from indoordepth.training.trainer import TrainingError, distributed_cleanup, train

USER_ERRORS = (CheckpointError, ConfigError, DatasetError, ManifestError, ShardFormatError, TrainingError, ValueError)
DEFAULTS = TrainConfig()
# Options that may change when resuming; everything else comes from the run's checkpoint.
RESUMABLE = {"max_steps", "time_limit", "workers", "device", "log_every", "checkpoint_every", "val_every",
             "val_samples", "compile", "epochs"}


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
    g = parser.add_argument_group("model (Tables IV–VI ablations)")
    option("--num-layers", "num_layers", "ResNet depth of both encoders", type=int, choices=(18, 34, 50))
    option("--residual-blocks", "residual_blocks", "residual pose blocks", type=int, choices=(0, 1, 2, 3))
    option("--pose-chain", "pose_chain", "rewarp: the authors' re-warping; compose: T0·T1·T2, one resampling",
           choices=("rewarp", "compose"))
    option("--encoder-weights", "encoder_weights", "torchvision ImageNet ResNet state dict (.pth) for both encoders",
           metavar="PATH")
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
    option("--lr-decay-epochs", "lr_decay_epochs", "epochs after which lr ×= --lr-decay", type=_ints)
    option("--lr-decay", "lr_decay", "learning-rate decay factor", type=float)
    option("--grad-clip", "grad_clip", "clip the global gradient norm", type=float)
    g = parser.add_argument_group("runtime")
    option("--seed", "seed", "run seed (model init, shuffle, augmentation, key sets)", type=int)
    option("--device", "device", "auto (CUDA if present), cpu, cuda or cuda:N")
    option("--amp", "amp", "mixed precision: auto = bf16 (fp16 + grad scaler without bf16) on CUDA, off on CPU",
           choices=("auto", "bf16", "fp16", "off"))
    g.add_argument("--no-channels-last", dest="channels_last", action="store_false", default=None,
                   help="keep NCHW on CUDA (default: channels_last)")
    g.add_argument("--compile", dest="compile", action="store_true", default=None, help="torch.compile the model (default: off)")
    option("--workers", "workers", "DataLoader worker processes", type=int)
    option("--log-every", "log_every", "steps between metrics.jsonl lines", type=int)
    option("--checkpoint-every", "checkpoint_every", "steps between checkpoints (also at each epoch end)", type=int)
    option("--val-every", "val_every", "steps between validations (0: at each epoch end)", type=int)
    option("--val-samples", "val_samples", "validation images per validation", type=int)
    option("--max-steps", "max_steps", "stop after this many steps (a checkpoint is written)", type=int)
    option("--time-limit", "time_limit", "stop after this many seconds (a checkpoint is written)", type=float)
    option("--max-nonfinite", "max_nonfinite", "consecutive non-finite losses that stop the run", type=int)
    return parser


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    values = {k: v for k, v in vars(args).items() if k in fields and v is not None}
    if args.shards:
        values["shards"] = tuple(args.shards)
    if args.image_size is not None:
        values["image_width"], values["image_height"] = args.image_size
    if args.no_plane_loss:
        values["plane_weight"] = 0.0
    if args.no_line_loss:
        values["line_weight"] = 0.0
    return values


def run_train(args: argparse.Namespace) -> int:
    overrides = _overrides(args)
    if args.resume is not None:
        if args.config is not None or args.run is not None:
            raise ConfigError("--resume takes the run's own config and folder; drop --config/--run")
        changed = sorted(set(overrides) - RESUMABLE)
        if changed:
            raise ConfigError(f"cannot change {', '.join(changed)} when resuming (only {', '.join(sorted(RESUMABLE))})")
        state = load(run_checkpoint_path(args.resume))
        config = config_from_dict(state["config"]).replace(**overrides)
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


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = "export" if argv[:1] == ["export"] else "train"
    try:
        if command == "export":
            return run_export(argv[1:])
        return run_train(build_parser().parse_args(argv))
    except USER_ERRORS as err:
        print(f"indoor-train{' export' if command == 'export' else ''}: error: {err}", file=sys.stderr)
        return 1
    finally:
        distributed_cleanup()


if __name__ == "__main__":
    sys.exit(main())

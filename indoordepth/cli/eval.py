"""`indoor-eval`: score a trained model on a test set with the paper's protocol (indoordepth/evaluate/protocols.py).

    indoor-eval CHECKPOINT TESTSET.h5 [--protocol nyu|scannet|sequence] [--out DIR] [--save-vis N] [--save-ply N]
                [--baselines] [--baselines-shards DIR [DIR ...]]

CHECKPOINT is a run folder (its checkpoints/last.pt), a training checkpoint, or a model written by
`indoor-train export`; it loads without running code and must match this code exactly (a
different encoder depth or missing weights is refused, naming the keys). TESTSET.h5 comes from
`indoor-prep build-testset`, re-hashed against its manifest OUT.json (a changed file is refused);
its protocol is used unless --protocol overrides it. The network sees
320×256 inputs; every protocol choice is printed and saved. Per image the prediction is median-
scaled to the ground truth (self-supervised depth has no scale of its own), then the metrics are
averaged. Outputs in --out: metrics.json (means, protocol, test-set checksum, checkpoint path,
step, config and training-data checksums), per_image.csv, vis/{worst,best}.png, ply/*.ply, all
written when the evaluation completes. One evaluation at a time writes a folder; a folder holding
the results of another evaluation (another checkpoint, test set or protocol) is refused unless
--force; what an earlier evaluation wrote and this one does not (vis/, ply/) is removed, saying so.
--baselines scores a median-scaled constant on the same images with the same protocol (metrics.json
`constant`); --baselines-shards adds the layout prior of those training shards (`layout_prior`),
both printed beneath the model's row (indoordepth/evaluate/baselines.py).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import torch

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_WIDTH
from indoordepth.cli.args import HelpFormatter, UsageError, run_command
from indoordepth.cli.config_options import command_options, options_parser
from indoordepth.evaluate import PROTOCOLS, evaluate
from indoordepth.evaluate.baselines import constant_disparity, layout_prior_predictor
from indoordepth.evaluate.scoring import EvalError, Predictor
from indoordepth.inference.disparity import network_disparity
from indoordepth.inference.model_file import open_depth_net
from indoordepth.machine import DEVICE_HELP, resolve_device
from indoordepth.options import non_negative_int, option, positive_int
from indoordepth.pipeline.testset_reader import TestSet
from indoordepth.run.checkpoint import resolve_checkpoint

PROG = "indoor-eval"
INTERRUPTED = "interrupted; nothing was written (the results already in --out are as they were)"


@dataclass(frozen=True)
class EvalOptions:
    """What indoor-eval scores, how, and what it writes."""

    checkpoint: Path = option(help="run folder, training checkpoint or exported model (.pt)", flag="CHECKPOINT")
    testset: Path = option(help="test set written by indoor-prep build-testset", flag="TESTSET.h5")
    protocol: str | None = option(
        None, help="evaluation protocol (default: the one the test set was built for)", choices=sorted(PROTOCOLS)
    )
    out: Path | None = option(
        None,
        help="output folder (default: <run folder or checkpoint folder>/eval-<test set stem>-<protocol>)",
        metavar="DIR",
        output=True,
    )
    batch_size: int = option(16, help="images per forward pass", argtype=positive_int)
    device: str = option("auto", help=DEVICE_HELP)
    amp: bool = option(False, help="bf16 autocast on CUDA (default: float32)")
    save_vis: int = option(
        0,
        help="vis/worst.png and vis/best.png: the N worst and N best images by AbsRel "
        "(input | predicted depth | ground truth | AbsRel error)",
        argtype=non_negative_int,
        metavar="N",
    )
    save_ply: int = option(
        0,
        help="ply/*.ply: coloured point clouds of the median-scaled prediction of the first N images",
        argtype=non_negative_int,
        metavar="N",
    )
    force: bool = option(
        False, help="replace the results of another evaluation (another checkpoint, test set or protocol) in --out"
    )
    baselines: bool = option(
        False,
        help="also score a median-scaled constant on the same images with the same protocol, printed beneath "
        "the model's row and stored in metrics.json under 'constant'",
    )
    baselines_shards: tuple[Path, ...] | None = option(
        None,
        help="training shards built with --with-depth: also score their layout prior (the per-pixel median of "
        "their normalised depth; all of it is read into memory), stored under 'layout_prior'; implies --baselines",
        metavar="DIR",
        default_text="",
    )
    no_progress: bool = option(False, help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    """indoor-eval's parser: one option per `EvalOptions` field."""
    return options_parser(PROG, __doc__, {"eval": EvalOptions}, formatter_class=HelpFormatter)


def default_out_dir(checkpoint: Path, testset: Path, protocol: str) -> Path:
    """<base>/eval-<test set stem>-<protocol>; base = the run folder for RUN/checkpoints/X.pt, else X.pt's folder.

    checkpoint: a file, as `resolve_checkpoint` gives it (RUN → RUN/checkpoints/last.pt).
    """
    checkpoint = Path(checkpoint)
    base = checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent
    return base / f"eval-{Path(testset).stem}-{protocol}"


def run(args: argparse.Namespace) -> int:
    """Score the checkpoint on the test set and write metrics.json and the rest to the output folder."""
    return evaluate_checkpoint(command_options(args, "eval", EvalOptions))


def evaluate_checkpoint(args: EvalOptions) -> int:
    """indoor-eval with `args`: score, write and print (`run`)."""
    device = resolve_device(args.device)
    if args.amp and device.type != "cuda":
        raise UsageError(f"--amp (bf16 autocast) is for CUDA; the device is {device}")
    with TestSet(args.testset) as testset:  # checks the file before the model is loaded
        protocol = args.protocol or testset.protocol
    checkpoint = resolve_checkpoint(args.checkpoint)
    out = args.out if args.out is not None else default_out_dir(checkpoint, args.testset, protocol)
    if out.exists() and not out.is_dir():
        raise EvalError(f"{out}: the output folder (--out) is a file")
    baselines: dict[str, Predictor] = {}
    if args.baselines or args.baselines_shards:
        baselines["constant"] = constant_disparity
    if args.baselines_shards:
        baselines["layout_prior"] = layout_prior_predictor(args.baselines_shards)
    model = open_depth_net(checkpoint, device)
    net, config, state, network_size = model.net, model.config, model.state, model.network_size
    print(f"{model.summary()}, {'bf16 autocast' if args.amp else 'float32'}")
    if network_size != (TRAIN_WIDTH, TRAIN_HEIGHT):
        print(
            f"note: the model was trained at {config.data.image_width}x{config.data.image_height}: the protocol's "
            f"{TRAIN_WIDTH}x{TRAIN_HEIGHT} input is resized to that and the disparity back"
        )
    meta = {
        "checkpoint": str(checkpoint.resolve()),
        "checkpoint_format": state["format"],
        "step": state.get("step"),
        "epoch": state.get("epoch"),
        "config": config.to_dict(),
        "dataset_sha256": state.get("dataset_sha256", []),
        "checkpoint_package_version": state.get("package_version"),
        "checkpoint_git_commit": state.get("git_commit"),
        "amp": "bf16" if args.amp else "off",
        "checkpoint_source": state.get("source"),  # an `indoor-train import-authors` export: the files' sha256s
    }
    if args.baselines_shards:
        meta["baselines_shards"] = [str(folder.resolve()) for folder in args.baselines_shards]
    result = evaluate(
        partial(network_disparity, net, amp_dtype=torch.bfloat16 if args.amp else None, network_size=network_size),
        args.testset,
        protocol=args.protocol,
        batch_size=args.batch_size,
        device=device,
        out_dir=out,
        save_vis=args.save_vis,
        save_ply=args.save_ply,
        progress=not args.no_progress,
        meta=meta,
        replace=args.force,
        baselines=baselines,
    )
    print(result.format_table())
    written = (
        ["metrics.json", "per_image.csv"] + (["vis/"] if args.save_vis else []) + (["ply/"] if args.save_ply else [])
    )
    print(f"{result.num_evaluated} images in {result.seconds:.1f} s; wrote {', '.join(written)} to {out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """indoor-eval: a user error is one line and exit 1, Ctrl-C exit 130 (`run_command`)."""
    return run_command(PROG, build_parser().parse_args, run, argv, interrupted=INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())

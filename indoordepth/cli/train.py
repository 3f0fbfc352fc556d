"""`indoor-train`: train IndoorDepth on shards, resume a run, or export its depth model.

    indoor-train SHARD_DIR... [--run RUN] [options]     train (defaults: the paper's model)
    indoor-train SHARD_DIR... --init-from MODEL.pt      fine-tune: start from an export's or checkpoint's networks
    indoor-train --resume RUN [--max-steps N ...]       continue a run exactly where it stopped
    indoor-train export RUN OUT.pt                      depth net + config, for indoor-eval/predict
    indoor-train export RUN OUT.onnx [--image-size WxH] the depth net as an ONNX graph, for onnxruntime/predict
    indoor-train import-authors FOLDER OUT.pt           the authors' save_model folder (encoder.pth, depth.pth,
                                                        pose_*.pth) as an export, for indoor-eval/predict/--init-from
    torchrun --nproc_per_node 8 -m indoordepth.cli.train SHARD_DIR... --run-dir RUN   several GPUs (DDP)
"""  # fmt: skip  # --help prints this docstring raw; the formatter would dedent the usage lines

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from indoordepth.cli.args import HelpFormatter, OneLineParser, UsageError, run_command
from indoordepth.cli.config_options import command_options, options_parser
from indoordepth.cli.train_options import add_config_options, config_overrides
from indoordepth.config import resolve_config
from indoordepth.inference.onnx_export import export_onnx
from indoordepth.inference.onnx_format import DYNAMIC, SUFFIX, is_onnx_path
from indoordepth.network_size import parse_size, size_text
from indoordepth.options import option
from indoordepth.run.checkpoint import export_depth_model, resolve_checkpoint
from indoordepth.run.resume import resume_config
from indoordepth.training.authors import import_authors
from indoordepth.training.trainer import distributed_cleanup, train

# Ctrl-C in the training loop writes a checkpoint and says so (trainer.StopFlag); this is the line for
# one before the loop (loading, checking the shards) or after it, and for export and import-authors.
INTERRUPTED = "interrupted; a run resumes from its last checkpoint (--resume RUN), if it has one"


def build_parser() -> argparse.ArgumentParser:
    """Training's parser: the run's folder and files, then one option per config field (`add_config_options`)."""
    parser = OneLineParser(prog="indoor-train", formatter_class=HelpFormatter, description=__doc__)
    add_config_options(parser)
    return parser


def train_command(args: argparse.Namespace) -> int:
    overrides = config_overrides(args)
    resume = None
    if args.resume is not None:
        config, resume = resume_config(args.resume, overrides, args.config, args.run)
        run_dir = args.resume
    else:
        config = resolve_config(args.config, overrides)
        run_dir = args.run or Path("runs") / time.strftime("indoordepth-%Y%m%d-%H%M%S")
    summary = train(config, run_dir, resume, progress=not args.no_progress)
    return 0 if summary.stopped_by != "signal" else 130


EXPORT_FORMATS = ("pt", "onnx")


def image_size_arg(text: str) -> tuple[int, int]:
    """argparse type: 'WxH' → (W, H); whether the networks take that size is checked with the export."""
    try:
        return parse_size(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {text!r}") from None


FORCE_HELP = "replace an OUT of other content (without it, one is refused; the same content is written again)"


@dataclass(frozen=True)
class ExportOptions:
    """The run `indoor-train export` writes the depth model of, and the file it writes."""

    run: Path = option(help="run folder or training checkpoint (or, for ONNX, an exported .pt)", flag="RUN")
    out: Path = option(help="the file to write: OUT.pt, or OUT.onnx", flag="OUT", output=True)
    format: str | None = option(
        None, help=f"default: onnx for an OUT ending in {SUFFIX}, else pt", choices=EXPORT_FORMATS
    )
    image_size: tuple[int, int] | None = option(
        None,
        help="ONNX only: fix the graph's image size (each side a multiple of 32, at least 64; default: "
        f"{DYNAMIC}, any such size, the batch always dynamic)",
        argtype=image_size_arg,
        metavar="WxH",
    )
    force: bool = option(False, help=FORCE_HELP)


@dataclass(frozen=True)
class ImportAuthorsOptions:
    """The authors' weights folder `indoor-train import-authors` converts, and the export it writes."""

    folder: Path = option(help="the authors' weights folder (e.g. models/weights_29)", flag="FOLDER")
    out: Path = option(help="", flag="OUT.pt", output=True)
    force: bool = option(False, help=FORCE_HELP)


def export_parser() -> argparse.ArgumentParser:
    """`indoor-train export`'s parser: one option per `ExportOptions` field."""
    return options_parser(
        "indoor-train export",
        "Write a run's depth net and config (no optimiser, no pose net) to OUT.pt for "
        "indoor-eval and indoor-predict, or to OUT.onnx: an ONNX graph (image batch and K^-1 in, "
        'depth out) for onnxruntime and indoor-predict (README, "Export and deploy"). RUN may also '
        "be a .pt export (e.g. of import-authors) when writing ONNX.",
        {"export": ExportOptions},
        formatter_class=HelpFormatter,
    )


def export_format(args: ExportOptions) -> str:
    """'pt' or 'onnx': --format, else OUT's suffix; UsageError where they, or --image-size, contradict it."""
    by_suffix = "onnx" if is_onnx_path(args.out) else "pt"
    chosen = args.format or by_suffix
    if args.out.suffix.lower() in (".pt", SUFFIX) and chosen != by_suffix:
        raise UsageError(
            f"{args.out}: --format {chosen} contradicts the suffix {args.out.suffix} (indoor-predict "
            "reads the format from it); name the file OUT.pt or OUT.onnx"
        )
    if args.image_size is not None and chosen != "onnx":
        raise UsageError(
            f"--image-size {size_text(args.image_size)}: fixes the size of an ONNX graph only (OUT.onnx "
            "or --format onnx); a .pt model takes the sizes it was trained for"
        )
    return chosen


def export_command(namespace: argparse.Namespace) -> int:
    """export: the run's depth model to OUT.pt or OUT.onnx."""
    args = command_options(namespace, "export", ExportOptions)
    chosen = export_format(args)
    source = resolve_checkpoint(args.run)
    if chosen == "onnx":
        info = export_onnx(source, args.out, args.image_size, args.force)
        sizes = f"fixed {size_text(info.image_size)}" if info.image_size else "dynamic, multiples of 32"
        print(
            f"exported the depth model of {source} (step {info.step}) to {args.out}: ONNX opset {info.opset}, "
            f"image batch (N, 3, H, W) in [0, 1] and K_inv (N, 3, 3) in, depth out; H and W {sizes}"
        )
        if not is_onnx_path(args.out):
            print(f"note: indoor-predict takes a model for ONNX by its suffix: rename {args.out} to end in {SUFFIX}")
        return 0
    export = export_depth_model(source, args.out, args.force)
    print(f"exported the depth model of {source} (step {export['step']}) to {args.out}")
    return 0


def import_authors_parser() -> argparse.ArgumentParser:
    """`indoor-train import-authors`' parser: one option per `ImportAuthorsOptions` field."""
    return options_parser(
        "indoor-train import-authors",
        "Convert a folder written by the "
        "authors' save_model (fcntes/IndoorDepth) into an export OUT.pt for indoor-eval, "
        "indoor-predict and --init-from. Reads encoder.pth and depth.pth, and pose_encoder.pth, "
        "pose_rec.pth, pose.pth, pose_third.pth when present (adam.pth is not needed).",
        {"import_authors": ImportAuthorsOptions},
    )


def import_authors_command(namespace: argparse.Namespace) -> int:
    """import-authors: the authors' weights folder as an export OUT.pt."""
    args = command_options(namespace, "import_authors", ImportAuthorsOptions)
    result = import_authors(args.folder, args.out, args.force)
    model, data = result.config.model, result.config.data
    what = (
        f"depth net and pose net ({model.residual_blocks} residual blocks, {model.pose_input_order} pose input order)"
        if result.has_pose_net
        else "depth net only (no pose_*.pth files: a depth-only export; --init-from starts only the depth net)"
    )
    print(
        f"imported the authors' ResNet-{model.num_layers} {what}, trained at "
        f"{data.image_width}x{data.image_height}, from {args.folder} to {args.out}"
    )
    return 0


SUBCOMMANDS = {
    "export": (export_parser, export_command),
    "import-authors": (import_authors_parser, import_authors_command),
}


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    """A subcommand's arguments (args.command set), or training's (args.command None)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv[:1] and argv[0] in SUBCOMMANDS else None
    args = SUBCOMMANDS[command][0]().parse_args(argv[1:]) if command else build_parser().parse_args(argv)
    args.command = command
    return args


def dispatch(args: argparse.Namespace) -> int:
    return SUBCOMMANDS[args.command][1](args) if args.command else train_command(args)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return run_command("indoor-train", parse, dispatch, argv, interrupted=INTERRUPTED)
    finally:
        distributed_cleanup()


if __name__ == "__main__":
    sys.exit(main())

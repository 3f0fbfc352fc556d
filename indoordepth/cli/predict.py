"""`indoor-predict`: depth maps for your own images, folders and videos.

    indoor-predict CHECKPOINT INPUT... --out DIR [--intrinsics fx,fy,cx,cy] [--ply] [--every N]

CHECKPOINT: a run folder, a training checkpoint or a model written by `indoor-train export`
(loads on a machine without CUDA): OUT.pt, or OUT.onnx, which runs through onnxruntime on the
CPU without PyTorch (pip install 'indoordepth[onnx]'). INPUT: PNG/JPG images of any size,
folders (their images, sorted), or video files (every frame, or every N-th with --every; frames are named
<video stem>_<frame:06d>). The whole image is area-resized to 320×256 for the network (no crop)
and the depth is resized back to the input's size. Per input, in DIR:

    <name>_depth.png      uint16 millimetres, 0 = invalid or beyond --max-depth
    <name>_depth.npy      float32 metres, every pixel
    <name>_depth_vis.png  colourised depth: the image's 2nd-98th percentile, near = dark, far = bright
                          (as indoor-eval's pictures), black = 0 in the PNG; a legend strip below
    <name>.ply            coloured point cloud (with --ply)

An input that cannot be decoded, or is cut short, is skipped and listed; the others are
written. Inputs whose outputs would have the same name (a.png and a.jpg, or clip_000000.png
beside clip.avi), and an input folder or the folder of an input file as DIR, are refused before
anything is written, and so is a network size whose batch would not fit the free memory.

SCALE: self-supervised monocular depth is known only up to one global factor. These "metres" are
the network's own scale; without ground truth no median scaling is possible, so they are not
calibrated metric depth (evaluation scales each image to its ground truth, indoor-eval).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from indoordepth.camera import MAX_DEPTH_M
from indoordepth.cli.args import HelpFormatter, UsageError, run_command
from indoordepth.cli.config_options import command_options, options_parser
from indoordepth.inference.input_files import InputError, iter_inputs
from indoordepth.inference.model_size import memory_problem
from indoordepth.inference.onnx_format import is_onnx_path
from indoordepth.inference.output_files import MAX_PNG_DEPTH_M
from indoordepth.inference.predict import DepthFunction, predict_inputs
from indoordepth.machine import DEVICE_HELP
from indoordepth.network_size import size_text
from indoordepth.options import option, positive_int

PROG = "indoor-predict"
INTERRUPTED = (
    "interrupted; the outputs written so far are whole (each file is written at once): run the same "
    "command again for the rest"
)


def intrinsics_arg(text: str) -> tuple[float, float, float, float]:
    """argparse type: 'fx,fy,cx,cy' in pixels, fx and fy > 0."""
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected fx,fy,cx,cy (4 numbers), got {text!r}") from None
    for name, value in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)):
        if not math.isfinite(value) or (name in ("fx", "fy") and value <= 0):
            kind = "a finite number > 0" if name in ("fx", "fy") else "a finite number"
            raise argparse.ArgumentTypeError(f"{name} must be {kind}, got {value:g} in {text!r}")
    return fx, fy, cx, cy


def max_depth_arg(text: str) -> float:
    """argparse type: metres in (0, 65.535], the range of a uint16 millimetre PNG."""
    value = float(text)
    if not 0 < value <= MAX_PNG_DEPTH_M:
        raise argparse.ArgumentTypeError(f"must be in (0, {MAX_PNG_DEPTH_M}] m, got {text}")
    return value


@dataclass(frozen=True)
class PredictOptions:
    """The model indoor-predict runs, on what, and what it writes."""

    checkpoint: Path = option(
        help="run folder, training checkpoint or exported model (.pt, or .onnx: onnxruntime, no PyTorch)",
        flag="CHECKPOINT",
    )
    inputs: tuple[Path, ...] = option(help="image files, folders of images, or video files", flag="INPUT")
    out: Path = option(help="output folder (created if needed)", metavar="DIR", output=True)
    intrinsics: tuple[float, float, float, float] | None = option(
        None,
        help="camera intrinsics in pixels of the input's own resolution, for every input "
        "(default: the NYU Kinect RGB camera scaled from 640x480 to each input's size)",
        argtype=intrinsics_arg,
        metavar="fx,fy,cx,cy",
    )
    ply: bool = option(False, help="also write <name>.ply, the depth back-projected with the intrinsics")
    every: int = option(1, help="videos: every N-th frame", argtype=positive_int, metavar="N")
    batch_size: int = option(8, help="images per forward pass", argtype=positive_int)
    device: str = option("auto", help=f"{DEVICE_HELP} (an .onnx model: auto or cpu)")
    max_depth: float = option(
        MAX_DEPTH_M,
        help="farther pixels are 0 (invalid) in the PNG, the colour map and the PLY (network scale)",
        argtype=max_depth_arg,
        metavar="METRES",
    )
    no_progress: bool = option(False, help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    """indoor-predict's parser: one option per `PredictOptions` field."""
    return options_parser(PROG, __doc__, {"predict": PredictOptions}, formatter_class=HelpFormatter)


# The PyTorch path imports torch in its functions, not at the top: predicting with an .onnx model must not load it.


def load_torch_model(args: PredictOptions) -> tuple[DepthFunction, tuple[int, int] | None]:
    """The depth function of a run, checkpoint or .pt export on --device, saying what was loaded, and the
    size it runs the network at when that takes the machine's memory (on the CPU; else None)."""
    from indoordepth.inference.model_file import open_depth_net
    from indoordepth.inference.predict_torch import predict_depth
    from indoordepth.machine import resolve_device

    model = open_depth_net(args.checkpoint, resolve_device(args.device))
    print(model.summary())
    depth_of = partial(
        predict_depth, model.net, device=model.device, batch_size=args.batch_size, network_size=model.network_size
    )
    return depth_of, model.network_size if model.device.type == "cpu" else None


def load_onnx_model(args: PredictOptions) -> tuple[DepthFunction, tuple[int, int] | None]:
    """The depth function of an exported .onnx model (onnxruntime on the CPU, no torch), saying what was loaded,
    and the size it runs the network at."""
    from indoordepth.inference.predict_onnx import OnnxDepthModel, predict_depth

    if args.device not in ("auto", "cpu"):
        raise UsageError(
            f"--device {args.device}: an .onnx model runs on the CPU (onnxruntime); use --device cpu, or "
            "a .pt model for CUDA"
        )
    model = OnnxDepthModel.load(args.checkpoint)
    info = model.info
    sizes = f"fixed at {size_text(info.image_size)}" if info.image_size else "dynamic"
    print(
        f"model {args.checkpoint}: ONNX opset {info.opset} ({sizes}), exported from step {info.step} of "
        f"{info.source_format} sha256 {info.source_sha256[:12]}…, ResNet-{info.config['model']['num_layers']} depth "
        f"net at {size_text(info.network_size)}; onnxruntime, CPU"
    )
    return partial(predict_depth, model, batch_size=args.batch_size), info.network_size


def run(args: argparse.Namespace) -> int:
    """Predict and write the depth of every input to --out, listing the inputs skipped."""
    return predict(command_options(args, "predict", PredictOptions))


def predict(args: PredictOptions) -> int:
    """indoor-predict with `args` (`run`)."""
    inputs = iter_inputs(args.inputs, args.every)  # checks every path before the model loads
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"{args.out}: the output folder (--out) is a file")
    out = args.out.resolve()
    folder = next((path for path in args.inputs if path.is_dir() and path.resolve() == out), None)
    if folder is not None:
        raise InputError(
            f"{args.out}: the output folder (--out) is the input folder {folder}: a later run would take "
            "the depth pictures for photos; choose another --out"
        )
    beside = next((path for path in args.inputs if path.is_file() and path.resolve().parent == out), None)
    if beside is not None:
        raise InputError(
            f"{args.out}: the output folder (--out) is the folder of the input {beside}: the depth pictures "
            "would lie beside the photos and a later run on that folder would take them for photos; choose "
            "another --out"
        )
    depth_of, network_size = load_onnx_model(args) if is_onnx_path(args.checkpoint) else load_torch_model(args)
    if network_size is not None:
        problem = memory_problem(network_size, args.batch_size)
        if problem is not None:
            raise InputError(f"{args.checkpoint}: {problem}; use a smaller --batch-size")
    print(
        "intrinsics: "
        + (
            "fx={}, fy={}, cx={}, cy={} (given)".format(*args.intrinsics)
            if args.intrinsics
            else "NYU RGB camera scaled from 640x480 to each input's size (default)"
        )
    )
    summary = predict_inputs(
        depth_of,
        inputs,
        args.out,
        intrinsics=args.intrinsics,
        batch_size=args.batch_size,
        max_depth=args.max_depth,
        ply=args.ply,
        progress=not args.no_progress,
        total=inputs.total if not args.no_progress else None,
    )
    if not summary.names:
        raise InputError(f"no input could be decoded: {'; '.join(inputs.skipped)}")
    files = "_depth.png (uint16 mm), _depth.npy (float32 m), _depth_vis.png" + (", .ply" if summary.ply else "")
    print(f"{len(summary.names)} image(s) → {summary.out_dir}: <name>{files}")
    if inputs.skipped:
        print(f"skipped {len(inputs.skipped)} input(s) that could not be decoded:")
        for reason in inputs.skipped:
            print(f"  {reason}")
    print(
        "note: depth is in the network's own scale (self-supervised, up to one unknown factor); "
        f"without ground truth no median scaling is possible. PNG/PLY keep depths up to {args.max_depth} m."
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """indoor-predict: a user error is one line and exit 1, Ctrl-C exit 130 (`run_command`)."""
    return run_command(PROG, build_parser().parse_args, run, argv, interrupted=INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())

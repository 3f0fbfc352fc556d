"""Import the authors' weights (fcntes/IndoorDepth `save_model` folders) as an indoordepth export.

The authors' `save_model` writes one state dict per network into a folder:

    encoder.pth       depth encoder; also the ints `height`, `width`, `use_stereo`, and `encoder.fc.*`
                      (torchvision's unused classifier) — all four are dropped
    depth.pth         depth decoder: `decoder.{2s+w}.conv.conv.*` = up-convolution w of stage s
                      (s = 0 at 1/32 … 4 at full resolution), `decoder.10.conv.*` = coefficient head
    pose_encoder.pth  6-channel pose encoder (also `encoder.fc.*`, dropped)
    pose_rec.pth      stage-0 pose head     } `net.0/1/2/3` = squeeze, conv1, conv2, out
    pose.pth          stage-1 pose head     }
    pose_third.pth    stage-2 pose head     }
    adam.pth          optimiser state (not read)

A folder with only encoder.pth and depth.pth (an evaluation-only release) gives a depth-only
export. The encoders' keys are already this project's (`encoder.conv1.weight`, …). The export's
config records the authors' pose input order ("temporal") and image size, and its "source" the
sha256 of every file read. Every file loads with weights_only=True, zip or legacy (pre-1.6) format.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch import Tensor, nn

from indoordepth.config import ConfigError, TrainConfig
from indoordepth.model.depth_net import DepthNet
from indoordepth.model.resnet import AUTHORS_ENCODER_EXTRAS
from indoordepth.model.weights import check_state, load_state_dict_file
from indoordepth.provenance import sha256_file
from indoordepth.run.checkpoint import EXPORT_FORMAT, VERSION, CheckpointError, provenance, save_model_file
from indoordepth.training.objective import pose_net_of

ENCODER_FILE = "encoder.pth"
DEPTH_FILE = "depth.pth"
POSE_ENCODER_FILE = "pose_encoder.pth"
POSE_HEAD_FILES = ("pose_rec.pth", "pose.pth", "pose_third.pth")  # stages 0, 1, 2
POSE_FILES = (POSE_ENCODER_FILE,) + POSE_HEAD_FILES
CLASSIFIER_PREFIX = "encoder.fc."
# The authors' PoseDecoder keeps its convolutions in one ModuleList `net`, in this order.
POSE_HEAD_LAYERS = ("squeeze", "conv1", "conv2", "out")
# The released model: two residual pose blocks, frames in time order (their predict_poses_*).
AUTHORS_RESIDUAL_BLOCKS = len(POSE_HEAD_FILES) - 1
AUTHORS_POSE_INPUT_ORDER = "temporal"
SOURCE_KIND = "fcntes/IndoorDepth save_model folder"


@dataclass(frozen=True)
class AuthorsImport:
    """What `import_authors` wrote: the export dict, its config and whether it holds a pose net."""

    export: dict[str, Any]
    config: TrainConfig
    has_pose_net: bool


def _encoder_layers(state: Mapping[str, Any]) -> int:
    """ResNet depth of an authors' encoder state dict (checked key by key afterwards)."""
    if "encoder.layer1.0.conv3.weight" in state:
        return 50
    return 34 if "encoder.layer3.5.conv1.weight" in state else 18


def _depth_key(key: str, num_stages: int) -> str:
    """The authors' depth-file key of a DepthNet key (their encoder keys are ours)."""
    if key.startswith("encoder."):
        return key
    parts = key.split(".")  # decoder.upconvs_{w}.{s}.rest or decoder.head.rest
    if parts[1] == "head":
        return ".".join(["decoder", str(2 * num_stages), *parts[2:]])
    which, stage = int(parts[1].removeprefix("upconvs_")), int(parts[2])
    return ".".join(["decoder", str(2 * stage + which), *parts[3:]])


def _pose_key(key: str) -> str:
    """The authors' key of a PoseNet key, within its file (see `_pose_file`)."""
    if key.startswith("encoder."):
        return key
    _, _, layer, param = key.split(".")  # heads.{stage}.{layer}.{param}
    return f"net.{POSE_HEAD_LAYERS.index(layer)}.{param}"


def _pose_file(key: str) -> str:
    return POSE_ENCODER_FILE if key.startswith("encoder.") else POSE_HEAD_FILES[int(key.split(".")[1])]


def _map_state(
    module: nn.Module,
    files: dict[str, dict[str, Any]],
    file_of: Callable[[str], str],
    authors_key: Callable[[str], str],
    folder: Path,
) -> dict[str, Tensor]:
    """The module's state dict from the authors' files: every key present, none left over, shapes equal."""
    own = module.state_dict()
    expected: dict[str, dict[str, Tensor]] = {name: {} for name in files}  # per file, by the authors' keys
    for key, tensor in own.items():
        expected[file_of(key)][authors_key(key)] = tensor
    for name, state in files.items():
        check_state(expected[name], state, f"{folder / name}: does not match the {type(module).__name__}")
    return {key: files[file_of(key)][authors_key(key)] for key in own}


def _image_size(encoder: dict[str, Any], path: Path) -> tuple[int, int]:
    """(width, height) the authors trained at, from encoder.pth's ints (TrainConfig checks their range)."""
    for name in ("width", "height"):
        value = encoder.get(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise CheckpointError(f"{path}: key {name!r} must be an int (the training image size), got {value!r}")
    return encoder["width"], encoder["height"]


def _pose_files_present(folder: Path) -> list[str]:
    """The pose files in `folder`: all of POSE_FILES or none; CheckpointError naming the first missing one."""
    pose_present = [name for name in POSE_FILES if (folder / name).exists()]
    if pose_present and len(pose_present) < len(POSE_FILES):
        missing = next(name for name in POSE_FILES if name not in pose_present)
        raise CheckpointError(
            f"{folder / missing}: no such file (the folder has {', '.join(pose_present)}: a pose net "
            f"needs all of {', '.join(POSE_FILES)}; without any of them the import is depth-only)"
        )
    return pose_present


def _authors_config(encoder: dict[str, Any], encoder_path: Path, width: int, height: int) -> TrainConfig:
    """The config of the authors' networks: the encoder's depth, their pose net, their image size."""
    try:
        return TrainConfig.of(
            num_layers=_encoder_layers(encoder),
            residual_blocks=AUTHORS_RESIDUAL_BLOCKS,
            pose_input_order=AUTHORS_POSE_INPUT_ORDER,
            image_width=width,
            image_height=height,
        )
    except ConfigError as err:
        raise CheckpointError(f"{encoder_path}: {err}") from err


def _pose_state(folder: Path, config: TrainConfig) -> dict[str, Tensor]:
    """The pose net's state dict from the four pose files of `folder` (their classifier keys dropped)."""
    pose_files = {name: load_state_dict_file(folder / name) for name in POSE_FILES}
    pose_files[POSE_ENCODER_FILE] = {
        k: v for k, v in pose_files[POSE_ENCODER_FILE].items() if not k.startswith(CLASSIFIER_PREFIX)
    }
    return _map_state(pose_net_of(config.model), pose_files, _pose_file, _pose_key, folder)


def import_authors(folder: Path, out: Path, force: bool = False, log: Callable[[str], None] = print) -> AuthorsImport:
    """Convert an authors' save_model folder into an export at `out` (atomic write; an `out` of other
    content is refused unless force, `run/checkpoint.save_model_file`).

    The depth net always; the pose net when all of pose_encoder.pth, pose_rec.pth, pose.pth and
    pose_third.pth are present (none of them: depth-only; some: an error naming the missing one).
    Raises WeightsError (CheckpointError for the folder and image size) naming the file and keys
    for anything missing, foreign or mis-shaped.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CheckpointError(f"{folder}: not a folder (expected the authors' save_model folder)")
    encoder_path = folder / ENCODER_FILE
    encoder = load_state_dict_file(encoder_path)
    width, height = _image_size(encoder, encoder_path)
    encoder = {
        k: v for k, v in encoder.items() if k not in AUTHORS_ENCODER_EXTRAS and not k.startswith(CLASSIFIER_PREFIX)
    }
    depth = load_state_dict_file(folder / DEPTH_FILE)
    pose_present = _pose_files_present(folder)
    config = _authors_config(encoder, encoder_path, width, height)
    depth_net = DepthNet(config.model.num_layers)
    num_stages = len(depth_net.decoder.upconvs_0)
    export: dict[str, Any] = {
        "format": EXPORT_FORMAT,
        "version": VERSION,
        "config": config.to_dict(),
        "depth_net": _map_state(
            depth_net,
            {ENCODER_FILE: encoder, DEPTH_FILE: depth},
            lambda key: ENCODER_FILE if key.startswith("encoder.") else DEPTH_FILE,
            lambda key: _depth_key(key, num_stages),
            folder,
        ),
        "step": None,
        "epoch": None,
        "dataset_sha256": [],
    }
    read = [ENCODER_FILE, DEPTH_FILE]
    if pose_present:
        export["pose_net"] = _pose_state(folder, config)
        read += list(POSE_FILES)
    export["source"] = {
        "kind": SOURCE_KIND,
        "folder": str(folder.resolve()),
        "sha256": {name: sha256_file(folder / name) for name in read},
    }
    export.update(provenance())
    save_model_file(Path(out), export, force, log)
    return AuthorsImport(export=export, config=config, has_pose_net=bool(pose_present))

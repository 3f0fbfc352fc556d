"""IndoorDepth networks, geometry and losses (paper §III); see docs/model.md."""

from indoordepth.model.depth_net import DepthNet, DepthOutput, coefficients_to_disparity
from indoordepth.model.losses import (
    IndoorDepthLoss,
    LossConfig,
    LossResult,
    default_stage_weights,
    line_loss,
    normalize_points,
    photometric_error,
    plane_loss,
    smoothness_loss,
    ssim,
)
from indoordepth.model.pose_net import PoseNet, ViewSynthesis
from indoordepth.model.resnet import ResnetEncoder, load_imagenet_weights

__all__ = [
    "DepthNet",
    "DepthOutput",
    "IndoorDepthLoss",
    "LossConfig",
    "LossResult",
    "PoseNet",
    "ResnetEncoder",
    "ViewSynthesis",
    "coefficients_to_disparity",
    "default_stage_weights",
    "line_loss",
    "load_imagenet_weights",
    "normalize_points",
    "photometric_error",
    "plane_loss",
    "smoothness_loss",
    "ssim",
]

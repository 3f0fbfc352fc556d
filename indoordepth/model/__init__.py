"""IndoorDepth networks, geometry and losses (paper §III); see docs/model.md."""

from indoordepth.model.depth_net import DepthNet, DepthOutput, coefficients_to_disparity
from indoordepth.model.losses import (
    IndoorDepthLoss,
    LossConfig,
    LossFrames,
    LossResult,
    default_stage_weights,
    line_loss,
    normalize_points,
    photometric_error,
    plane_loss,
    smoothness_loss,
    ssim,
)
from indoordepth.model.pose_net import PoseNet
from indoordepth.model.resnet import ResnetEncoder, load_imagenet_weights
from indoordepth.model.shapes import check_shape
from indoordepth.model.view_synthesis import ViewSynthesis, synthesize_views

__all__ = [
    "DepthNet",
    "DepthOutput",
    "IndoorDepthLoss",
    "LossConfig",
    "LossFrames",
    "LossResult",
    "PoseNet",
    "ResnetEncoder",
    "ViewSynthesis",
    "check_shape",
    "coefficients_to_disparity",
    "default_stage_weights",
    "line_loss",
    "load_imagenet_weights",
    "normalize_points",
    "photometric_error",
    "plane_loss",
    "smoothness_loss",
    "ssim",
    "synthesize_views",
]

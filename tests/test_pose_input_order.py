"""The pose input order: "temporal" (the authors', Monodepth2) against "target-first"."""

from __future__ import annotations

import pytest
import torch

from indoordepth.config import ConfigError, TrainConfig, config_from_dict
from indoordepth.model.geometry import invert_transform, pose_vector_to_matrix
from indoordepth.model.pose_net import PoseNet
from indoordepth.training.objective import SelfSupervisedObjective

HEIGHT, WIDTH = 64, 64


def twin_nets() -> tuple[PoseNet, PoseNet]:
    torch.manual_seed(0)
    temporal = PoseNet(num_residual_blocks=1, input_order="temporal").eval()
    target_first = PoseNet(num_residual_blocks=1, input_order="target-first").eval()
    target_first.load_state_dict(temporal.state_dict())
    return temporal, target_first


@pytest.mark.slow
def test_temporal_order_swaps_and_inverts_for_a_source_before_the_target() -> None:
    temporal, target_first = twin_nets()
    target, view = torch.rand(2, 3, HEIGHT, WIDTH), torch.rand(2, 3, HEIGHT, WIDTH)
    with torch.no_grad():
        for stage in range(2):
            before = temporal(target, view, stage, source_before=True)
            # The same head on cat(view, target), read as T_{s→t} and inverted.
            swapped = target_first(view, target, stage)
            torch.testing.assert_close(before, invert_transform(swapped))
            torch.testing.assert_close(before @ swapped, torch.eye(4).expand(2, 4, 4), atol=1e-6, rtol=0)
            after = temporal(target, view, stage, source_before=False)
            torch.testing.assert_close(after, target_first(target, view, stage))


def test_invert_transform_is_the_rigid_inverse() -> None:
    torch.manual_seed(1)
    T = pose_vector_to_matrix(0.3 * torch.randn(4, 3, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64))
    torch.testing.assert_close(invert_transform(T), torch.linalg.inv(T))


def test_temporal_order_needs_to_know_where_the_source_is() -> None:
    temporal, target_first = twin_nets()
    image = torch.rand(1, 3, HEIGHT, WIDTH)
    with pytest.raises(ValueError, match="source_before"):
        temporal(image, image, 0)
    target_first(image, image, 0)  # target-first does not need it
    with pytest.raises(ValueError, match="input_order"):
        PoseNet(input_order="reversed")


def test_pose_net_defaults_to_the_temporal_order_as_the_training_config() -> None:
    assert PoseNet().input_order == TrainConfig().model.pose_input_order == "temporal"


def test_pose_input_order_is_validated_saved_and_defaults_to_the_authors() -> None:
    assert TrainConfig().model.pose_input_order == "temporal"
    with pytest.raises(ConfigError, match="pose_input_order must be one of"):
        TrainConfig.of(pose_input_order="reversed")
    config = TrainConfig.of(pose_input_order="target-first")
    assert config.to_dict()["model"]["pose_input_order"] == "target-first"
    assert config_from_dict(config.to_dict()).model.pose_input_order == "target-first"
    assert SelfSupervisedObjective(config.model, config.loss).pose_net.input_order == "target-first"
    # Configs saved without the field describe pose nets trained with the target first.
    old = {k: v for k, v in TrainConfig().flat().items() if k != "pose_input_order"}
    assert config_from_dict(old).model.pose_input_order == "target-first"

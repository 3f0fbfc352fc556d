"""The options that let a pose network find the motion sooner, each keeping the paper's default:
a flip-equivariant pose, separate rotation and translation output scales, a learning rate of its
own; and the CPU's small-map convolution they all run through."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from indoordepth.config import ConfigError, TrainConfig
from indoordepth.model.conv import SMALL_MAP_POSITIONS, Conv2d, conv2d_as_matmul
from indoordepth.model.geometry import backproject
from indoordepth.model.pose_net import POSE_OUTPUT_SCALE, PoseNet
from indoordepth.model.view_synthesis import synthesize_views
from indoordepth.training.objective import SelfSupervisedObjective, pose_net_of
from indoordepth.training.schedule import learning_rate
from indoordepth.training.setup import parameter_groups

MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))


def _pair(seed: int, batch: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return torch.rand(batch, 3, 64, 96, generator=generator), torch.rand(batch, 3, 64, 96, generator=generator)


@pytest.mark.parametrize("source_before", [True, False])
def test_an_unflipped_pose_of_a_mirrored_pair_is_the_mirrored_pose_of_the_pair(source_before: bool) -> None:
    torch.manual_seed(0)
    net = PoseNet(num_residual_blocks=0).eval()
    target, view = _pair(1)
    flipped = torch.tensor([True, False, True, False])

    def mirrored(x: torch.Tensor) -> torch.Tensor:  # the flip augmentation
        return torch.where(flipped[:, None, None, None], x.flip(-1), x)

    with torch.no_grad():
        plain = net(target, view, 0, source_before)
        equivariant = net(mirrored(target), mirrored(view), 0, source_before, flipped=flipped)
    expected = torch.where(flipped[:, None, None], MIRROR @ plain @ MIRROR, plain)
    torch.testing.assert_close(equivariant, expected, rtol=1e-5, atol=1e-6)


def test_without_flags_the_pose_net_sees_the_frames_as_they_are() -> None:
    torch.manual_seed(0)
    net = PoseNet(num_residual_blocks=0).eval()
    target, view = _pair(2)
    with torch.no_grad():
        assert torch.equal(net(target, view, 0, False), net(target, view, 0, False, flipped=torch.zeros(4, dtype=bool)))


def test_the_output_scales_multiply_rotation_and_translation_apart() -> None:
    target, view = _pair(3)
    outputs = {}
    for scales in ((POSE_OUTPUT_SCALE, POSE_OUTPUT_SCALE), (0.02, 0.1)):
        torch.manual_seed(0)
        net = PoseNet(num_residual_blocks=0, rotation_scale=scales[0], translation_scale=scales[1]).eval()
        with torch.no_grad():
            outputs[scales] = net.heads[0](net.encoder(torch.cat([target, view], 1))[-1])
    (rotation, translation), (scaled_rotation, scaled_translation) = outputs.values()
    torch.testing.assert_close(scaled_rotation, 2 * rotation)
    torch.testing.assert_close(scaled_translation, 10 * translation)


def test_the_pose_options_reach_the_pose_net_and_default_to_monodepth2s() -> None:
    default = pose_net_of(TrainConfig().model)
    assert default.heads[0].rotation_scale == default.heads[0].translation_scale == POSE_OUTPUT_SCALE == 0.01
    tuned = pose_net_of(TrainConfig.of(pose_translation_scale=0.1, pose_rotation_scale=0.02).model)
    assert (tuned.heads[-1].rotation_scale, tuned.heads[-1].translation_scale) == (0.02, 0.1)
    with pytest.raises(ConfigError, match="pose_translation_scale must be a finite number > 0"):
        TrainConfig.of(pose_translation_scale=0.0)


def test_the_objective_hands_the_flips_to_the_pose_net_only_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[object] = []
    real = PoseNet.forward

    def spy(self, target, view, stage, source_before=None, flipped=None):
        seen.append(flipped)
        return real(self, target, view, stage, source_before, flipped)

    monkeypatch.setattr(PoseNet, "forward", spy)
    target, view = _pair(4, batch=2)
    K = torch.tensor([[80.0, 0, 48], [0, 80.0, 32], [0, 0, 1]]).expand(2, 3, 3)
    points = backproject(torch.ones(2, 1, 64, 96), torch.linalg.inv(K))
    flipped = torch.tensor([True, False])
    for unflip in (False, True):
        net = pose_net_of(TrainConfig.of(residual_blocks=0, pose_unflip=unflip).model)
        synthesize_views(
            net, target, view, points, K, "compose", source_before=False, flipped=flipped if unflip else None
        )
    assert seen[0] is None and seen[1] is flipped


def test_a_pose_learning_rate_gives_the_pose_net_its_own_group_scaled_by_the_schedule() -> None:
    config = TrainConfig.of(lr=3e-4, pose_lr=1e-3, lr_warmup_steps=10, lr_schedule="cosine", residual_blocks=0)
    objective = SelfSupervisedObjective(config.model, config.loss)
    depth_group, pose_group = parameter_groups(objective, config.optim)
    assert {id(p) for p in depth_group["params"]} == {id(p) for p in objective.depth_net.parameters()}
    assert {id(p) for p in pose_group["params"]} == {id(p) for p in objective.pose_net.parameters()}
    lr = learning_rate(config.optim, 4, 0, 100)
    assert lr * pose_group["lr_scale"] == pytest.approx(lr * 1e-3 / 3e-4)
    [single] = parameter_groups(objective, TrainConfig.of(residual_blocks=0).optim)  # the paper's: one group
    assert len(single["params"]) == len(list(objective.parameters()))


@pytest.mark.parametrize(
    "shape", [(8, 512, 1, 2, 512, 1), (8, 256, 2, 3, 512, 2), (3, 64, 2, 3, 6, 1), (2, 256, 1, 2, 6, 1)]
)
def test_the_small_map_convolution_equals_torchs_forward_and_backward(shape: tuple[int, ...]) -> None:
    batch, channels, height, width, out_channels, stride = shape
    generator = torch.Generator().manual_seed(5)
    x = torch.randn(batch, channels, height, width, generator=generator, requires_grad=True)
    weight = (0.05 * torch.randn(out_channels, channels, 3, 3, generator=generator)).requires_grad_()
    bias = torch.randn(out_channels, generator=generator, requires_grad=True)
    reference = F.conv2d(x, weight, bias, stride, 1)
    ours = conv2d_as_matmul(x, weight, bias, (stride, stride), (1, 1), (1, 1))
    torch.testing.assert_close(ours, reference, rtol=1e-5, atol=1e-5)
    grads = torch.autograd.grad((reference * reference).sum(), (x, weight, bias))
    ours_grads = torch.autograd.grad((ours * ours).sum(), (x, weight, bias))
    for a, b in zip(ours_grads, grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_the_conv_module_multiplies_matrices_only_for_tiny_output_maps(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[int, ...]] = []
    import indoordepth.model.conv as conv

    real = conv.conv2d_as_matmul

    def counted(x: torch.Tensor, *args: object) -> torch.Tensor:
        calls.append(tuple(x.shape))
        return real(x, *args)

    monkeypatch.setattr(conv, "conv2d_as_matmul", counted)
    layer = Conv2d(16, 16, 3, 1, 1)
    assert set(layer.state_dict()) == {"weight", "bias"}  # nn.Conv2d's names: state dicts load unchanged
    with torch.no_grad():
        layer(torch.rand(1, 16, 2, 4))  # 8 positions
        layer(torch.rand(1, 16, 3, 4))  # 12
    assert calls == [(1, 16, 2, 4)] and SMALL_MAP_POSITIONS == 8

"""Networks: torchvision-compatible encoder, DepthNet's disparity, PoseNet's stage chaining."""

from pathlib import Path

import numpy as np
import pytest
import torch

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_K, TRAIN_WIDTH
from indoordepth.model.depth_net import DepthNet, coefficients_to_disparity
from indoordepth.model.geometry import backproject, norm_pix_coords
from indoordepth.model.losses import IndoorDepthLoss, LossConfig, LossFrames
from indoordepth.model.pose_net import PoseNet
from indoordepth.model.resnet import ResnetEncoder, load_imagenet_weights
from indoordepth.model.view_synthesis import ViewSynthesis, synthesize_views
from indoordepth.model.weights import WeightsError

HEIGHT, WIDTH = 64, 96

# torchvision.models.resnet18().state_dict().keys(), in order (torchvision 0.x, all versions).
TORCHVISION_RESNET18_KEYS = (
    "conv1.weight",
    "bn1.weight",
    "bn1.bias",
    "bn1.running_mean",
    "bn1.running_var",
    "bn1.num_batches_tracked",
    "layer1.0.conv1.weight",
    "layer1.0.bn1.weight",
    "layer1.0.bn1.bias",
    "layer1.0.bn1.running_mean",
    "layer1.0.bn1.running_var",
    "layer1.0.bn1.num_batches_tracked",
    "layer1.0.conv2.weight",
    "layer1.0.bn2.weight",
    "layer1.0.bn2.bias",
    "layer1.0.bn2.running_mean",
    "layer1.0.bn2.running_var",
    "layer1.0.bn2.num_batches_tracked",
    "layer1.1.conv1.weight",
    "layer1.1.bn1.weight",
    "layer1.1.bn1.bias",
    "layer1.1.bn1.running_mean",
    "layer1.1.bn1.running_var",
    "layer1.1.bn1.num_batches_tracked",
    "layer1.1.conv2.weight",
    "layer1.1.bn2.weight",
    "layer1.1.bn2.bias",
    "layer1.1.bn2.running_mean",
    "layer1.1.bn2.running_var",
    "layer1.1.bn2.num_batches_tracked",
    "layer2.0.conv1.weight",
    "layer2.0.bn1.weight",
    "layer2.0.bn1.bias",
    "layer2.0.bn1.running_mean",
    "layer2.0.bn1.running_var",
    "layer2.0.bn1.num_batches_tracked",
    "layer2.0.conv2.weight",
    "layer2.0.bn2.weight",
    "layer2.0.bn2.bias",
    "layer2.0.bn2.running_mean",
    "layer2.0.bn2.running_var",
    "layer2.0.bn2.num_batches_tracked",
    "layer2.0.downsample.0.weight",
    "layer2.0.downsample.1.weight",
    "layer2.0.downsample.1.bias",
    "layer2.0.downsample.1.running_mean",
    "layer2.0.downsample.1.running_var",
    "layer2.0.downsample.1.num_batches_tracked",
    "layer2.1.conv1.weight",
    "layer2.1.bn1.weight",
    "layer2.1.bn1.bias",
    "layer2.1.bn1.running_mean",
    "layer2.1.bn1.running_var",
    "layer2.1.bn1.num_batches_tracked",
    "layer2.1.conv2.weight",
    "layer2.1.bn2.weight",
    "layer2.1.bn2.bias",
    "layer2.1.bn2.running_mean",
    "layer2.1.bn2.running_var",
    "layer2.1.bn2.num_batches_tracked",
    "layer3.0.conv1.weight",
    "layer3.0.bn1.weight",
    "layer3.0.bn1.bias",
    "layer3.0.bn1.running_mean",
    "layer3.0.bn1.running_var",
    "layer3.0.bn1.num_batches_tracked",
    "layer3.0.conv2.weight",
    "layer3.0.bn2.weight",
    "layer3.0.bn2.bias",
    "layer3.0.bn2.running_mean",
    "layer3.0.bn2.running_var",
    "layer3.0.bn2.num_batches_tracked",
    "layer3.0.downsample.0.weight",
    "layer3.0.downsample.1.weight",
    "layer3.0.downsample.1.bias",
    "layer3.0.downsample.1.running_mean",
    "layer3.0.downsample.1.running_var",
    "layer3.0.downsample.1.num_batches_tracked",
    "layer3.1.conv1.weight",
    "layer3.1.bn1.weight",
    "layer3.1.bn1.bias",
    "layer3.1.bn1.running_mean",
    "layer3.1.bn1.running_var",
    "layer3.1.bn1.num_batches_tracked",
    "layer3.1.conv2.weight",
    "layer3.1.bn2.weight",
    "layer3.1.bn2.bias",
    "layer3.1.bn2.running_mean",
    "layer3.1.bn2.running_var",
    "layer3.1.bn2.num_batches_tracked",
    "layer4.0.conv1.weight",
    "layer4.0.bn1.weight",
    "layer4.0.bn1.bias",
    "layer4.0.bn1.running_mean",
    "layer4.0.bn1.running_var",
    "layer4.0.bn1.num_batches_tracked",
    "layer4.0.conv2.weight",
    "layer4.0.bn2.weight",
    "layer4.0.bn2.bias",
    "layer4.0.bn2.running_mean",
    "layer4.0.bn2.running_var",
    "layer4.0.bn2.num_batches_tracked",
    "layer4.0.downsample.0.weight",
    "layer4.0.downsample.1.weight",
    "layer4.0.downsample.1.bias",
    "layer4.0.downsample.1.running_mean",
    "layer4.0.downsample.1.running_var",
    "layer4.0.downsample.1.num_batches_tracked",
    "layer4.1.conv1.weight",
    "layer4.1.bn1.weight",
    "layer4.1.bn1.bias",
    "layer4.1.bn1.running_mean",
    "layer4.1.bn1.running_var",
    "layer4.1.bn1.num_batches_tracked",
    "layer4.1.conv2.weight",
    "layer4.1.bn2.weight",
    "layer4.1.bn2.bias",
    "layer4.1.bn2.running_mean",
    "layer4.1.bn2.running_var",
    "layer4.1.bn2.num_batches_tracked",
    "fc.weight",
    "fc.bias",
)


def intrinsics(batch: int, height: int = HEIGHT, width: int = WIDTH) -> tuple[torch.Tensor, torch.Tensor]:
    """The NYU training K rescaled to height × width, repeated per sample, and its inverse."""
    scale = np.diag([width / TRAIN_WIDTH, height / TRAIN_HEIGHT, 1.0])
    K = torch.tensor(scale @ TRAIN_K, dtype=torch.float32).expand(batch, 3, 3).contiguous()
    return K, torch.linalg.inv(K)


def smooth_images(batch: int, seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    v, u = torch.meshgrid(torch.linspace(0, 1, HEIGHT), torch.linspace(0, 1, WIDTH), indexing="ij")
    phases = 6.28 * torch.rand(batch, 3, 1, 1, generator=generator)
    return 0.5 + 0.4 * torch.sin(3.0 * u + 2.0 * v + phases) * torch.cos(2.0 * u - 1.5 * v + phases)


def save_imagenet_like_file(path: Path, num_layers: int = 18, counters: bool = True, seed: int = 0) -> dict:
    """A torchvision-style ImageNet state dict (random values, classifier included) saved to path."""
    torch.manual_seed(seed)
    encoder = ResnetEncoder(num_layers)
    state = {}
    for name, tensor in encoder.state_dict().items():
        if name.endswith("running_var"):
            state[name] = 0.5 + torch.rand_like(tensor)
        elif tensor.is_floating_point():
            state[name] = 0.05 * torch.randn_like(tensor)
        else:
            state[name] = tensor + 7
    if not counters:
        state = {name: t for name, t in state.items() if not name.endswith("num_batches_tracked")}
    state["fc.weight"] = torch.randn(1000, encoder.num_ch_enc[-1])
    state["fc.bias"] = torch.randn(1000)
    torch.save(state, path)
    return state


def test_encoder_state_dict_keys_equal_torchvision_resnet18_without_the_classifier() -> None:
    assert len(TORCHVISION_RESNET18_KEYS) == 122
    expected = [name for name in TORCHVISION_RESNET18_KEYS if not name.startswith("fc.")]
    assert list(ResnetEncoder(18).state_dict()) == expected


def test_imagenet_weights_load_from_a_torchvision_file_with_its_classifier(tmp_path: Path) -> None:
    path = tmp_path / "resnet18.pth"
    state = save_imagenet_like_file(path)
    assert set(state) == set(TORCHVISION_RESNET18_KEYS)
    encoder = ResnetEncoder(18)
    load_imagenet_weights(encoder, path)
    for name, tensor in encoder.state_dict().items():
        assert torch.equal(tensor, state[name]), name


def test_imagenet_weights_load_from_a_file_without_batchnorm_counters(tmp_path: Path) -> None:
    path = tmp_path / "resnet18-old.pth"
    state = save_imagenet_like_file(path, counters=False)
    encoder = ResnetEncoder(18)
    load_imagenet_weights(encoder, path)
    assert torch.equal(encoder.layer1[0].conv1.weight, state["layer1.0.conv1.weight"])
    assert encoder.bn1.num_batches_tracked.item() == 0


@pytest.mark.slow
def test_pose_encoder_duplicates_and_halves_the_first_conv(tmp_path: Path) -> None:
    """Monodepth2: with both inputs equal, the 6-channel encoder computes the 3-channel one."""
    path = tmp_path / "resnet18.pth"
    state = save_imagenet_like_file(path)
    single, pair = ResnetEncoder(18), ResnetEncoder(18, num_input_images=2)
    load_imagenet_weights(single, path)
    load_imagenet_weights(pair, path)
    torch.testing.assert_close(pair.conv1.weight, torch.cat([state["conv1.weight"]] * 2, dim=1) / 2)
    image = torch.rand(1, 3, HEIGHT, WIDTH)
    single.eval()
    pair.eval()
    with torch.no_grad():
        torch.testing.assert_close(pair(torch.cat([image, image], dim=1))[-1], single(image)[-1])


def test_a_missing_weights_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match="nowhere.pth: no such PyTorch weights file"):
        load_imagenet_weights(ResnetEncoder(18), tmp_path / "nowhere.pth")


@pytest.mark.slow
def test_weights_of_another_architecture_are_rejected_naming_the_keys(tmp_path: Path) -> None:
    path = tmp_path / "resnet34.pth"
    save_imagenet_like_file(path, num_layers=34)
    with pytest.raises(
        WeightsError, match=r"resnet34.pth: does not match a ResNet-18 encoder — unexpected: layer1\.2\.bn1"
    ):
        load_imagenet_weights(ResnetEncoder(18), path)
    with pytest.raises(WeightsError, match=r"missing: layer1\.0\.bn3"):
        load_imagenet_weights(ResnetEncoder(50), path)


def test_weights_with_a_wrong_shape_are_rejected_naming_the_tensor(tmp_path: Path) -> None:
    path = tmp_path / "resnet18.pth"
    state = save_imagenet_like_file(path)
    state["layer2.0.conv1.weight"] = torch.zeros(128, 64, 5, 5)
    torch.save(state, path)
    expected = (
        r"shape mismatch: layer2\.0\.conv1\.weight \(128, 64, 5, 5\) in the file, \(128, 64, 3, 3\) in the model$"
    )
    with pytest.raises(WeightsError, match=expected):
        load_imagenet_weights(ResnetEncoder(18), path)


def test_a_file_that_is_not_a_state_dict_is_rejected(tmp_path: Path) -> None:
    garbage, listing = tmp_path / "garbage.pth", tmp_path / "list.pth"
    garbage.write_bytes(b"not a checkpoint")
    torch.save([torch.zeros(1)], listing)
    with pytest.raises(WeightsError, match="garbage.pth: not a PyTorch weights file"):
        load_imagenet_weights(ResnetEncoder(18), garbage)
    with pytest.raises(WeightsError, match="list.pth: does not hold a state dict"):
        load_imagenet_weights(ResnetEncoder(18), listing)


@pytest.mark.parametrize("num_layers", [18, 34, 50])
def test_encoder_returns_five_feature_maps_from_half_to_one_32nd(num_layers: int) -> None:
    encoder = ResnetEncoder(num_layers)
    with torch.no_grad():
        features = encoder(torch.rand(1, 3, HEIGHT, WIDTH))
    assert [tuple(f.shape[1:]) for f in features] == [
        (channels, HEIGHT // 2 ** (i + 1), WIDTH // 2 ** (i + 1)) for i, channels in enumerate(encoder.num_ch_enc)
    ]


def test_encoder_rejects_unknown_depth() -> None:
    with pytest.raises(ValueError, match="num_layers"):
        ResnetEncoder(101)


def test_disparity_is_never_negative() -> None:
    torch.manual_seed(0)
    _, K_inv = intrinsics(3)
    rays = norm_pix_coords(K_inv, HEIGHT, WIDTH)
    scales = torch.tensor([1e-3, 1.0, 1e3]).view(3, 1, 1, 1)
    for features in (torch.randn(3, 3, HEIGHT, WIDTH) * scales, -0.7 * rays * scales, rays * 0):
        coeff, disparity = coefficients_to_disparity(features, rays)
        # Non-negative before the clamp (PLNet's modulation, Cauchy–Schwarz): the clamp only removes rounding.
        unclamped = (coeff * rays).sum(1, keepdim=True)
        bound = 1e-6 * features.norm(dim=1, keepdim=True) * rays.norm(dim=1, keepdim=True)
        assert (unclamped >= -bound).all() and (disparity >= 0).all()


def test_disparity_is_the_plane_coefficients_dot_the_pixel_ray() -> None:
    """Eq. 1 with PLNet's modulation: coᵀK⁻¹p = f·p̂ + |f||p̂|, twice f·p̂ when f ∥ p̂."""
    torch.manual_seed(1)
    _, K_inv = intrinsics(2)
    rays = norm_pix_coords(K_inv, HEIGHT, WIDTH)
    features = torch.randn(2, 3, HEIGHT, WIDTH)
    coeff, disparity = coefficients_to_disparity(features, rays)
    torch.testing.assert_close(disparity, (coeff * rays).sum(1, keepdim=True))
    norms = features.norm(dim=1, keepdim=True) * rays.norm(dim=1, keepdim=True)
    expected = (features * rays).sum(1, keepdim=True) + norms
    torch.testing.assert_close(disparity, expected)
    _, parallel = coefficients_to_disparity(0.3 * rays, rays)
    torch.testing.assert_close(parallel, 2 * (0.3 * rays * rays).sum(1, keepdim=True))


def test_depth_net_gives_full_resolution_coefficients_and_depth_as_inverse_disparity() -> None:
    torch.manual_seed(2)
    _, K_inv = intrinsics(2)
    output = DepthNet()(torch.rand(2, 3, HEIGHT, WIDTH), K_inv)
    assert output.coeff.shape == (2, 3, HEIGHT, WIDTH)
    assert output.disparity.shape == output.depth.shape == (2, 1, HEIGHT, WIDTH)
    torch.testing.assert_close(output.depth, 1.0 / (output.disparity + 1e-7))


def test_depth_net_uses_the_intrinsics_of_each_sample() -> None:
    torch.manual_seed(3)
    net = DepthNet().eval()
    K, _ = intrinsics(2)
    K[1, 0, 2] = WIDTH - K[1, 0, 2]  # a flipped sample: cx → W − cx
    K_inv = torch.linalg.inv(K)
    images = torch.rand(2, 3, HEIGHT, WIDTH)
    with torch.no_grad():
        batched = net(images, K_inv).disparity
        for i in range(2):
            torch.testing.assert_close(batched[i : i + 1], net(images[i : i + 1], K_inv[i : i + 1]).disparity)


def test_a_flat_start_gives_every_seed_the_same_depth_and_a_gradient_to_its_head() -> None:
    _, K_inv = intrinsics(2)
    images = torch.rand(2, 3, HEIGHT, WIDTH)
    depths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        net = DepthNet()
        net.start_flat(2.5)
        depths.append(net(images, K_inv).depth.detach())
    torch.testing.assert_close(depths[0], depths[1])
    # Deepest at the principal point (p̂ = (0, 0, 1)), shallower towards the corners.
    assert 2.45 < float(depths[0].max()) <= 2.5 and float(depths[0].min()) > 1.5
    torch.manual_seed(0)
    net = DepthNet()
    net.start_flat(2.5)
    net(images, K_inv).depth.mean().backward()
    assert net.decoder.head.conv.weight.grad is not None and float(net.decoder.head.conv.weight.grad.abs().sum()) > 0


def test_depth_net_rejects_bad_inputs() -> None:
    net = DepthNet()
    _, K_inv = intrinsics(2)
    with pytest.raises(ValueError, match="multiple of 32"):
        net(torch.rand(2, 3, HEIGHT, 80), K_inv)
    with pytest.raises(ValueError, match="K_inv"):
        net(torch.rand(2, 3, HEIGHT, WIDTH), K_inv[:1])


def test_pose_net_has_one_shared_encoder_and_a_head_per_stage_with_separate_weights() -> None:
    torch.manual_seed(4)
    net = PoseNet(num_residual_blocks=2)
    assert net.num_stages == 3
    assert net.encoder.conv1.in_channels == 6
    weights = [head.conv1.weight for head in net.heads]
    assert len({w.data_ptr() for w in weights}) == 3
    assert not torch.equal(weights[0], weights[1])
    assert PoseNet(num_residual_blocks=0).num_stages == 1


def test_pose_net_predicts_a_rigid_transform_near_identity_at_initialisation() -> None:
    torch.manual_seed(5)
    net = PoseNet()
    T = net(torch.rand(2, 3, HEIGHT, WIDTH), torch.rand(2, 3, HEIGHT, WIDTH), stage=1, source_before=False)
    assert T.shape == (2, 4, 4)
    R = T[:, :3, :3]
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3).expand(2, 3, 3))
    assert torch.equal(T[:, 3], torch.tensor([[0.0, 0.0, 0.0, 1.0]] * 2))
    assert (T - torch.eye(4)).abs().max() < 0.1


def _set_constant_pose(net: PoseNet, stage: int, axisangle: list[float], translation: list[float]) -> None:
    """Make head `stage` output a fixed pose whatever its input."""
    head = net.heads[stage]
    with torch.no_grad():
        head.out.weight.zero_()
        head.out.bias.copy_(torch.tensor(axisangle + translation) / 0.01)


def _chains(net: PoseNet) -> tuple[ViewSynthesis, ...]:
    torch.manual_seed(6)
    K, K_inv = intrinsics(2)
    target, source = smooth_images(2, seed=1), smooth_images(2, seed=2)
    depth = 1.0 + 3.0 * torch.rand(2, 1, HEIGHT, WIDTH)
    with torch.no_grad():
        return tuple(
            synthesize_views(net, target, source, backproject(depth, K_inv), K, c, source_before=False)
            for c in ("rewarp", "compose")
        )


def test_rewarp_and_compose_agree_when_the_residual_heads_output_identity() -> None:
    torch.manual_seed(7)
    net = PoseNet(num_residual_blocks=2)
    for stage in (1, 2):
        _set_constant_pose(net, stage, [0.0] * 3, [0.0] * 3)
    rewarp, compose = _chains(net)
    for stage in range(3):
        torch.testing.assert_close(rewarp.transforms[stage], compose.transforms[stage])
        torch.testing.assert_close(rewarp.synthesized[stage], compose.synthesized[stage], rtol=0, atol=1e-5)


def test_rewarp_and_compose_agree_for_pure_rotations() -> None:
    """Rotational warps do not depend on depth, so re-warping equals warping once with T0 @ T1 @ T2."""
    torch.manual_seed(8)
    net = PoseNet(num_residual_blocks=2)
    for stage, axisangle in enumerate(([0.0, 0.03, 0.0], [0.02, 0.0, 0.0], [0.0, 0.0, 0.03])):
        _set_constant_pose(net, stage, axisangle, [0.0] * 3)
    rewarp, compose = _chains(net)
    interior = (..., slice(8, -8), slice(8, -8))
    for stage in range(3):
        difference = (rewarp.synthesized[stage] - compose.synthesized[stage])[interior].abs().max()
        assert difference < 2e-3, (stage, difference)
    assert (rewarp.synthesized[2] - rewarp.synthesized[0])[interior].abs().max() > 0.02


@pytest.mark.slow
@pytest.mark.parametrize("pose_chain", ["rewarp", "compose"])
def test_loss_views_warp_the_original_colours_with_the_transforms_of_the_jittered_inputs(pose_chain: str) -> None:
    torch.manual_seed(9)
    net = PoseNet(num_residual_blocks=2)
    K, K_inv = intrinsics(2)
    target, source = smooth_images(2, seed=1), smooth_images(2, seed=2)
    jittered_target, jittered_source = (0.8 * target + 0.1), (0.8 * source + 0.1)
    depth = 1.0 + 3.0 * torch.rand(2, 1, HEIGHT, WIDTH)
    with torch.no_grad():
        points = backproject(depth, K_inv)
        plain = synthesize_views(net, jittered_target, jittered_source, points, K, pose_chain, source_before=False)
        split = synthesize_views(
            net, jittered_target, jittered_source, points, K, pose_chain, source_colour=source, source_before=False
        )
    for stage in range(3):
        torch.testing.assert_close(split.transforms[stage], plain.transforms[stage])
        # The jitter is affine, so the warped originals map onto the warped jittered views.
        torch.testing.assert_close(0.8 * split.synthesized[stage] + 0.1, plain.synthesized[stage], rtol=0, atol=1e-5)


def test_pose_chain_must_be_rewarp_or_compose() -> None:
    net = PoseNet(num_residual_blocks=0)
    K, K_inv = intrinsics(1)
    image = torch.rand(1, 3, HEIGHT, WIDTH)
    with pytest.raises(ValueError, match="pose_chain"):
        synthesize_views(net, image, image, backproject(torch.ones(1, 1, HEIGHT, WIDTH), K_inv), K, "iterate")
    with pytest.raises(ValueError, match="stage"):
        net(image, image, stage=1)


@pytest.mark.slow
@pytest.mark.parametrize("pose_chain", ["rewarp", "compose"])
def test_gradients_reach_every_pose_head_and_the_depth_net(pose_chain: str) -> None:
    torch.manual_seed(9)
    depth_net, pose_net = DepthNet(), PoseNet(num_residual_blocks=2)
    K, K_inv = intrinsics(2)
    target = smooth_images(2, seed=3)
    sources = [smooth_images(2, seed=4), smooth_images(2, seed=5)]
    depth = depth_net(target, K_inv)
    points = backproject(depth.depth, K_inv)
    chains = [
        synthesize_views(pose_net, target, source, points, K, pose_chain, source_before=before)
        for source, before in zip(sources, (True, False), strict=True)
    ]
    pixels = HEIGHT * WIDTH
    frames = LossFrames(
        target=target,
        sources=tuple(sources),
        plane_keysets=torch.randint(0, pixels, (2, 4, 16)),
        line_keysets=torch.randint(0, pixels, (2, 3, 8)),
    )
    result = IndoorDepthLoss(LossConfig())(frames, depth, chains, points)
    result.total.backward()
    modules = {f"pose head {i}": head for i, head in enumerate(pose_net.heads)}
    modules |= {
        "pose encoder": pose_net.encoder,
        "depth encoder": depth_net.encoder,
        "depth decoder": depth_net.decoder,
    }
    for name, module in modules.items():
        gradients = [p.grad for p in module.parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in gradients), name
        assert any(g.abs().sum() > 0 for g in gradients), name

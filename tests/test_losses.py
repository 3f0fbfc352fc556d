"""Properties of the plane, line and smoothness terms and of the combined loss (eqs. 4–7, 20–21)."""

import numpy as np
import pytest
import torch

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_K, TRAIN_WIDTH
from indoordepth.model.depth_net import DepthOutput
from indoordepth.model.geometry import backproject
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
)
from indoordepth.model.view_synthesis import ViewSynthesis

HEIGHT, WIDTH = 32, 48
PIXELS = HEIGHT * WIDTH


def inverse_intrinsics(batch: int) -> torch.Tensor:
    scale = np.diag([WIDTH / TRAIN_WIDTH, HEIGHT / TRAIN_HEIGHT, 1.0])
    return torch.tensor(np.linalg.inv(scale @ TRAIN_K), dtype=torch.float64).expand(batch, 3, 3)


def plane_depth(batch: int) -> torch.Tensor:
    """Depth of the tilted plane 0.2·X − 0.1·Y + Z = 2 seen through the test camera."""
    rays = backproject(torch.ones(batch, 1, HEIGHT, WIDTH, dtype=torch.float64), inverse_intrinsics(batch))
    return 2.0 / (0.2 * rays[:, 0:1] - 0.1 * rays[:, 1:2] + rays[:, 2:3])


def keysets(batch: int, set_size: int, num_sets: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randint(0, PIXELS, (batch, set_size, num_sets), generator=generator)


def scene(batch: int = 2, seed: int = 0) -> dict:
    """Random but fixed loss inputs: target, two sources and their 3-stage synthesized views."""
    generator = torch.Generator().manual_seed(seed)

    def image() -> torch.Tensor:
        return torch.rand(batch, 3, HEIGHT, WIDTH, generator=generator, dtype=torch.float64)

    target = image()
    return {
        "target": target,
        "sources": [image(), image()],
        "synthesized": [[image() for _ in range(3)] for _ in range(2)],
        "coeff": torch.randn(batch, 3, HEIGHT, WIDTH, generator=generator, dtype=torch.float64),
        "depth": 1.0 + 3.0 * torch.rand(batch, 1, HEIGHT, WIDTH, generator=generator, dtype=torch.float64),
        "K_inv": inverse_intrinsics(batch),
        "plane_keysets": keysets(batch, 4, 32, seed),
        "line_keysets": keysets(batch, 3, 16, seed + 1),
    }


def combined(loss: IndoorDepthLoss, inputs: dict) -> LossResult:
    """The loss of `scene`'s inputs, the depth back-projected once as the objective does."""
    frames = LossFrames(
        target=inputs["target"],
        sources=tuple(inputs["sources"]),
        plane_keysets=inputs["plane_keysets"],
        line_keysets=inputs["line_keysets"],
    )
    depth = DepthOutput(coeff=inputs["coeff"], disparity=1.0 / inputs["depth"], depth=inputs["depth"])
    identity = torch.eye(4, dtype=inputs["depth"].dtype).expand(len(inputs["target"]), 4, 4)
    chains = [
        ViewSynthesis(transforms=[identity] * len(views), synthesized=list(views)) for views in inputs["synthesized"]
    ]
    return loss(frames, depth, chains, backproject(inputs["depth"], inputs["K_inv"]))


def test_plane_loss_is_zero_for_coplanar_points_and_positive_otherwise() -> None:
    depth = plane_depth(2)
    points = normalize_points(backproject(depth, inverse_intrinsics(2)), depth)
    sets = keysets(2, 4, 64)
    assert plane_loss(points, sets) < 1e-12
    bumped = depth.clone()
    bumped[:, :, HEIGHT // 2 :] *= 1.1
    bumped_points = normalize_points(backproject(bumped, inverse_intrinsics(2)), bumped)
    assert plane_loss(bumped_points, sets) > 1e-4


def test_line_loss_is_zero_for_collinear_points() -> None:
    """Pixels of one image row on a plane back-project onto one 3-D line."""
    depth = plane_depth(2)
    points = normalize_points(backproject(depth, inverse_intrinsics(2)), depth)
    row = 7
    columns = torch.randint(0, WIDTH, (2, 3, 40), generator=torch.Generator().manual_seed(1))
    assert line_loss(points, row * WIDTH + columns) < 1e-12
    assert line_loss(points, keysets(2, 3, 40)) > 1e-4


def test_plane_and_line_losses_measure_volume_and_area() -> None:
    """|AB × AC · AD| is the parallelepiped volume, ‖EF × EG‖ the parallelogram area."""
    points = torch.zeros(1, 3, 4, dtype=torch.float64)
    points[0, :, 1] = torch.tensor([2.0, 0.0, 0.0])
    points[0, :, 2] = torch.tensor([0.0, 3.0, 0.0])
    points[0, :, 3] = torch.tensor([1.0, 1.0, 0.5])
    corners = torch.tensor([[[0], [1], [2], [3]]])
    assert plane_loss(points, corners).item() == pytest.approx(3.0)
    assert line_loss(points, corners[:, :3]).item() == pytest.approx(6.0)


def test_empty_keysets_give_a_zero_loss_not_nan() -> None:
    points = torch.randn(2, 3, PIXELS, dtype=torch.float64, requires_grad=True)
    for loss, set_size in ((plane_loss, 4), (line_loss, 3)):
        value = loss(points, torch.zeros(2, set_size, 0, dtype=torch.int64))
        assert value.item() == 0.0
        no_valid = loss(points, keysets(2, set_size, 5), torch.zeros(2, dtype=torch.bool))
        assert no_valid.item() == 0.0
        (value + no_valid).backward()
        assert torch.isfinite(points.grad).all()


def test_invalid_keysets_are_left_out_of_the_mean() -> None:
    depth = plane_depth(2)
    points = normalize_points(backproject(depth, inverse_intrinsics(2)), depth)
    noise = torch.randn(points.shape, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    points = points + 0.05 * noise
    sets = keysets(2, 4, 20)
    only_first = plane_loss(points, sets, torch.tensor([True, False]))
    torch.testing.assert_close(only_first, plane_loss(points[:1], sets[:1]))
    per_set = torch.zeros(2, 20, dtype=torch.bool)
    per_set[1, :5] = True
    torch.testing.assert_close(plane_loss(points, sets, per_set), plane_loss(points[1:], sets[1:, :, :5]))


def test_plane_line_and_smoothness_losses_are_invariant_to_a_global_depth_scale() -> None:
    """Depth × s: points × s (normalised away by the mean depth), coefficients ÷ s (by mean |co|)."""
    inputs = scene()
    K_inv, depth = inputs["K_inv"], inputs["depth"]
    for scale in (0.1, 7.0):
        for loss, sets in ((plane_loss, inputs["plane_keysets"]), (line_loss, inputs["line_keysets"])):
            unit = loss(normalize_points(backproject(depth, K_inv), depth), sets)
            scaled = loss(normalize_points(backproject(scale * depth, K_inv), scale * depth), sets)
            torch.testing.assert_close(unit, scaled)
        torch.testing.assert_close(  # up to the 1e-7 guarding the normalisation
            smoothness_loss(inputs["coeff"] / scale, inputs["target"]),
            smoothness_loss(inputs["coeff"], inputs["target"]),
            rtol=1e-5,
            atol=0,
        )


def test_total_loss_is_invariant_to_a_global_depth_scale() -> None:
    inputs = scene()
    loss = IndoorDepthLoss()
    unit = combined(loss, inputs)
    scaled = combined(loss, inputs | {"depth": 5.0 * inputs["depth"], "coeff": inputs["coeff"] / 5.0})
    torch.testing.assert_close(unit.total, scaled.total)


def test_smoothness_is_zero_for_constant_coefficients_and_tolerates_edges_in_the_image() -> None:
    image = torch.zeros(1, 3, HEIGHT, WIDTH, dtype=torch.float64)
    assert smoothness_loss(torch.full((1, 3, HEIGHT, WIDTH), 0.3, dtype=torch.float64), image) == 0
    coeff = torch.ones(1, 3, HEIGHT, WIDTH, dtype=torch.float64)
    coeff[..., WIDTH // 2 :] = 2.0
    edge_image = image.clone()
    edge_image[..., WIDTH // 2 :] = 1.0
    assert smoothness_loss(coeff, edge_image) < 0.5 * smoothness_loss(coeff, image)


def test_default_loss_weights_the_residual_stages_only() -> None:
    """Eq. 21 with the authors' (0, 1, 1): L_ph = L_ph′¹ + β L_ph′², no loss on the initial pose."""
    inputs = scene()
    for chain in inputs["synthesized"]:
        for stage in range(3):
            chain[stage] = chain[stage].clone().requires_grad_()
    result = combined(IndoorDepthLoss(), inputs)
    terms = result.terms
    assert set(terms) == {
        "photometric_stage0",
        "photometric_stage1",
        "photometric_stage2",
        "photometric",
        "smoothness",
        "plane",
        "line",
    }
    residual_stages = terms["photometric_stage1"] + terms["photometric_stage2"]
    torch.testing.assert_close(terms["photometric"], residual_stages)
    regularisers = 0.2 * terms["smoothness"] + 2.0 * terms["plane"] + 0.5 * terms["line"]
    expected = terms["photometric"] + regularisers
    torch.testing.assert_close(result.total, expected)
    result.total.backward()
    assert all(chain[0].grad is None for chain in inputs["synthesized"])
    assert all(chain[2].grad.abs().sum() > 0 for chain in inputs["synthesized"])
    assert terms["photometric_stage0"] > 0


def test_photometric_term_sums_the_per_source_spatial_means() -> None:
    inputs = scene()
    terms = combined(IndoorDepthLoss(), inputs).terms
    expected = sum(photometric_error(chain[1], inputs["target"]).mean() for chain in inputs["synthesized"])
    torch.testing.assert_close(terms["photometric_stage1"], expected)


def test_min_reprojection_takes_the_per_pixel_minimum_over_sources() -> None:
    """Each source explains one half of the target: the per-pixel minimum is 0, the sum is not."""
    inputs = scene()
    target = inputs["target"]
    left, right = target.clone(), target.clone()
    left[..., WIDTH // 2 + 2 :] = 0.0  # the 3×3 SSIM windows need an overlap of 2 columns
    right[..., : WIDTH // 2 - 2] = 0.0
    inputs["synthesized"] = [[left] * 3, [right] * 3]
    minimum = combined(IndoorDepthLoss(LossConfig(min_reprojection=True)), inputs).terms["photometric_stage1"]
    summed = combined(IndoorDepthLoss(), inputs).terms["photometric_stage1"]
    assert minimum < 1e-12
    assert summed > 0.05


def test_automask_ignores_pixels_that_the_unwarped_source_already_explains() -> None:
    """A static camera: the unwarped sources equal the target, so no photometric loss remains."""
    inputs = scene()
    inputs["sources"] = [inputs["target"]] * 2
    masked = combined(IndoorDepthLoss(LossConfig(min_reprojection=True, automask=True)), inputs)
    assert masked.terms["photometric"] < 1e-12
    assert combined(IndoorDepthLoss(LossConfig(min_reprojection=True)), inputs).terms["photometric"] > 0.05


def test_loss_computes_in_float32_under_autocast() -> None:
    inputs = scene()
    for name in ("target", "coeff", "depth", "K_inv"):
        inputs[name] = inputs[name].float()
    inputs["sources"] = [s.float() for s in inputs["sources"]]
    inputs["synthesized"] = [[v.float() for v in chain] for chain in inputs["synthesized"]]
    reference = combined(IndoorDepthLoss(), inputs)
    half_views = [[v.bfloat16() for v in chain] for chain in inputs["synthesized"]]
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        autocast = combined(IndoorDepthLoss(), inputs | {"synthesized": half_views})
    assert autocast.total.dtype == torch.float32
    torch.testing.assert_close(autocast.total, reference.total, rtol=2e-2, atol=0)


def test_default_stage_weights_follow_the_authors() -> None:
    assert LossConfig().stage_weights == default_stage_weights(2) == (0.0, 1.0, 1.0)
    assert default_stage_weights(1) == (0.0, 1.0)
    assert default_stage_weights(0) == (1.0,)
    assert LossConfig(stage_weights=[1, 1]).stage_weights == (1.0, 1.0)  # as read from a config file


def test_invalid_configurations_and_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="min_reprojection"):
        LossConfig(automask=True)
    with pytest.raises(ValueError, match="stage_weights"):
        LossConfig(stage_weights=())
    with pytest.raises(ValueError, match="plane_weight"):
        LossConfig(plane_weight=-1.0)
    inputs = scene()
    with pytest.raises(ValueError, match="3 synthesized views"):
        combined(IndoorDepthLoss(), inputs | {"synthesized": [chain[:2] for chain in inputs["synthesized"]]})
    with pytest.raises(ValueError, match=r"coeff must have shape \(B, 3, H, W\) with B=2, H=32, W=48"):
        combined(IndoorDepthLoss(), inputs | {"coeff": inputs["coeff"][..., :-1]})
    with pytest.raises(ValueError, match="one view synthesis per source"):
        combined(IndoorDepthLoss(), inputs | {"synthesized": inputs["synthesized"][:1]})
    with pytest.raises(ValueError, match="int64"):
        plane_loss(torch.zeros(2, 3, PIXELS), inputs["plane_keysets"].int())
    with pytest.raises(ValueError, match=r"keysets must have shape \(B, 3, K\) with B=2, got \(2, 4, 32\)"):
        line_loss(torch.zeros(2, 3, PIXELS), inputs["plane_keysets"])
    with pytest.raises(ValueError, match="keyset_valid"):
        plane_loss(torch.zeros(2, 3, PIXELS), inputs["plane_keysets"], torch.ones(2))

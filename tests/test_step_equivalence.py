"""The faster training step computes the same loss and gradients as the straightforward one.

The reference below is the objective written out the plain way: every view warped by its own
`warp()` (one back-projection each), both the jittered and the original colours warped at every
stage, the plane and line terms back-projecting again, the logged weight-0 term computed. The
objective shares one back-projection and one projection per stage, skips the last jittered warp
and, on non-log steps, the weight-0 term.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from torch import Tensor

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_K, TRAIN_WIDTH
from indoordepth.config import TrainConfig
from indoordepth.model.depth_net import coefficients_to_disparity
from indoordepth.model.geometry import backproject, compose_transforms, norm_pix_coords, warp
from indoordepth.model.losses import LossResult
from indoordepth.model.view_synthesis import ViewSynthesis
from indoordepth.training.batch import TrainBatch
from indoordepth.training.objective import SelfSupervisedObjective, loss_frames

pytestmark = pytest.mark.slow

HEIGHT, WIDTH, BATCH = 64, 96, 2
# float64 throughout; only the order in which shared gradients are summed differs.
RTOL = 1e-10


def float64_batch(seed: int) -> TrainBatch:
    generator = torch.Generator().manual_seed(seed)

    def images() -> Tensor:
        return torch.rand(BATCH, 3, HEIGHT, WIDTH, generator=generator, dtype=torch.float64)

    scale = np.diag([WIDTH / TRAIN_WIDTH, HEIGHT / TRAIN_HEIGHT, 1.0])
    K = torch.tensor(scale @ TRAIN_K, dtype=torch.float64).expand(BATCH, 3, 3).contiguous()
    pixels = HEIGHT * WIDTH
    ones = torch.ones(BATCH, dtype=torch.bool)
    return TrainBatch(
        target=images(),
        source_before=images(),
        source_after=images(),
        target_aug=images(),
        source_before_aug=images(),
        source_after_aug=images(),
        K=K,
        plane_keysets=torch.randint(0, pixels, (BATCH, 4, 16), generator=generator),
        line_keysets=torch.randint(0, pixels, (BATCH, 3, 8), generator=generator),
        plane_valid=ones,
        line_valid=ones,
        flipped=~ones,
        jittered=ones,
        index=torch.arange(BATCH),
        epoch=torch.zeros(BATCH, dtype=torch.int64),
    )


def reference_loss(objective: SelfSupervisedObjective, batch: TrainBatch) -> LossResult:
    """The objective's loss computed the plain way (see the module docstring)."""
    K, K_inv = batch.K, torch.linalg.inv(batch.K)
    depth = objective.depth_net(batch.target_aug, K_inv)
    pose_net = objective.pose_net
    chains = []
    for source_aug, source, before in (
        (batch.source_before_aug, batch.source_before, True),
        (batch.source_after_aug, batch.source_after, False),
    ):
        view, colour, transforms, synthesized = source_aug, source, [], []
        for stage in range(pose_net.num_stages):
            transforms.append(pose_net(batch.target_aug, view, stage, before))
            if objective.pose_chain == "rewarp":
                view = warp(view, depth.depth, transforms[-1], K, K_inv)
                colour = warp(colour, depth.depth, transforms[-1], K, K_inv)
            else:
                total = compose_transforms(transforms)
                view = warp(source_aug, depth.depth, total, K, K_inv)
                colour = warp(source, depth.depth, total, K, K_inv)
            synthesized.append(colour)
        chains.append(ViewSynthesis(transforms=transforms, synthesized=synthesized))
    return objective.loss(loss_frames(batch), depth, chains, backproject(depth.depth, K_inv))


def loss_and_gradients(objective: SelfSupervisedObjective, loss: LossResult) -> tuple[LossResult, dict[str, Tensor]]:
    loss.total.backward()
    return loss, {name: p.grad.clone() for name, p in objective.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("pose_chain", ["rewarp", "compose"])
def test_shared_back_projection_gives_the_per_warp_loss_and_gradients(pose_chain: str) -> None:
    torch.manual_seed(0)
    config = TrainConfig.of(image_width=WIDTH, image_height=HEIGHT, pose_chain=pose_chain)
    objective = SelfSupervisedObjective(config.model, config.loss).double().train()
    reference_objective = copy.deepcopy(objective)
    batch = float64_batch(seed=1)
    ours, our_grads = loss_and_gradients(objective, objective(batch))
    theirs, their_grads = loss_and_gradients(reference_objective, reference_loss(reference_objective, batch))
    assert ours.terms.keys() == theirs.terms.keys()
    for name in ours.terms:
        torch.testing.assert_close(ours.terms[name], theirs.terms[name], rtol=RTOL, atol=0)
    torch.testing.assert_close(ours.total, theirs.total, rtol=RTOL, atol=0)
    assert our_grads.keys() == their_grads.keys() == {name for name, _ in objective.named_parameters()}
    for name, grad in our_grads.items():
        scale = their_grads[name].abs().max()
        assert (grad - their_grads[name]).abs().max() <= RTOL * scale, name


def test_leaving_out_the_weight_0_term_changes_neither_the_loss_nor_the_gradients() -> None:
    torch.manual_seed(0)
    config = TrainConfig.of(image_width=WIDTH, image_height=HEIGHT)
    objective = SelfSupervisedObjective(config.model, config.loss).double().train()
    without_objective = copy.deepcopy(objective)
    batch = float64_batch(seed=2)
    logged, logged_grads = loss_and_gradients(objective, objective(batch, weightless_terms=True))
    unlogged, unlogged_grads = loss_and_gradients(without_objective, without_objective(batch, weightless_terms=False))
    assert set(logged.terms) - set(unlogged.terms) == {"photometric_stage0"}
    assert torch.equal(logged.total, unlogged.total)
    for name, grad in logged_grads.items():
        assert torch.equal(grad, unlogged_grads[name]), name


def test_the_coefficient_norms_match_torch_linalg_vector_norm() -> None:
    generator = torch.Generator().manual_seed(3)
    features = torch.randn(2, 3, HEIGHT, WIDTH, generator=generator, requires_grad=True)
    K_inv = torch.linalg.inv(torch.tensor(TRAIN_K, dtype=torch.float32)).expand(2, 3, 3)
    rays = norm_pix_coords(K_inv, HEIGHT, WIDTH)
    coeff, disparity = coefficients_to_disparity(features, rays)
    feature_norm = torch.linalg.vector_norm(features, dim=1, keepdim=True)
    expected = features + rays * (feature_norm / torch.linalg.vector_norm(rays, dim=1, keepdim=True))
    torch.testing.assert_close(coeff, expected, rtol=1e-6, atol=1e-6)
    ours = torch.autograd.grad(disparity.sum() + coeff.sum(), features)[0]
    theirs = torch.autograd.grad((expected * rays).sum(1).clamp(min=0).sum() + expected.sum(), features)[0]
    torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)

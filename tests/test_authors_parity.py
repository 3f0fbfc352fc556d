"""Parity with the authors' code: their training forward, losses and gradients on one real batch.

`tests/data/authors_forward_golden.npz` holds one float64 forward and backward pass of the
authors' IndoorDepth code (fcntes/IndoorDepth at 0d56543) on two NYU triplets, one of them flipped,
with colour jitter and the authors' key sets; `tests/helpers/authors_files.py` regenerates its weights
from the stored fill rule. Here they are written in the authors' file layout, imported with
`import_authors`, and the project's own objective runs on the same batch in float64 with batch
norm in train mode.

Two passes: with the project's maths, and with its three documented differences replaced by the
authors' formulas ("aligned": projection by z + 1e-7, axis/(θ + 1e-7) in the rotation,
points / (mean depth + 1e-7)). The aligned pass shows that nothing else differs (agreement to
the golden's storage precision); the project's pass bounds what the differences do.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch import Tensor

from helpers.authors_files import authors_weights, load_golden, weights_checksum, write_authors_folder
from indoordepth.model import geometry, losses
from indoordepth.model.losses import photometric_error
from indoordepth.model.view_synthesis import ViewSynthesis, synthesize_views
from indoordepth.model.weights import load_state_strict
from indoordepth.run import checkpoint as ckpt
from indoordepth.training import objective as training_objective
from indoordepth.training.authors import import_authors
from indoordepth.training.batch import TrainBatch
from indoordepth.training.objective import SelfSupervisedObjective

pytestmark = pytest.mark.slow

SOURCES = ("m2", "p2")  # frame −2 (before the target) and +2 (after)
STAGE_FILES = ("pose_rec", "pose", "pose_third")  # the authors' stage-0, 1, 2 pose heads
HEAD_LAYERS = ("squeeze", "conv1", "conv2", "out")

# Tolerances, relative to the largest magnitude of the golden quantity (max |Δ| / max |golden|).
# The same float64 operations in the same order, only summation orders inside conv/BLAS differ:
# observed ≤ 1e-15 for the depth network.
DEPTH_RTOL = 1e-10
# Maps the golden stores as float32 (coefficients, eval-mode disparity, features, views) are the
# authors' float64 values rounded, ≤ 2⁻²⁴ relative each: observed 3e-8 (2.98e-8 for the views).
FLOAT32_RTOL = 2.0**-24 + DEPTH_RTOL
# Aligned poses pass through up to 14 encoder evaluations and two re-warps: observed 2.6e-13.
ALIGNED_POSE_RTOL = 1e-11
# Aligned photometric, smoothness, plane, line and total losses: observed 4e-15.
ALIGNED_LOSS_RTOL = 1e-13
# Gradients: float64 backward through the same graph, sums of ~1e5 products per weight taken in
# another order (BatchNorm's backward cancels strongly): observed ≤ 1.1e-10 (norms, worst: the
# coefficient head's bias) and 2.4e-11 (projections, relative to the norm). 1e-9 leaves room for
# another BLAS or thread count. Not compared with the project's maths: at these random weights
# the gradient is not smooth in the pose at the 1e-7 level (scaling the axis-angles by 1 + 1e-6
# in the authors' own maths moves per-tensor norms by up to 8 %), so the three epsilons move them
# by up to 11 % while the loss moves by 5e-7 (docs/model.md).
ALIGNED_GRAD_RTOL = 1e-9
# The project's own maths. The rotation's axis/(θ + 1e-7) scales axis-angles of θ ≈ 0.02 rad by
# 1 − 5e-6: observed 8.5e-8 on the stage-0 transforms.
PROJECT_T0_RTOL = 1e-6
# Every loss moves by the three epsilons: observed ≤ 1.6e-6 (photometric of one source and stage),
# 4.4e-7 (plane), 3e-7 (line), 4.9e-7 (total); the smoothness term does not see them (1e-16).
PROJECT_LOSS_RTOL = 1e-5
# Views warped with z + 1e-7 instead of z move by ~3e-5 px, which the random-weight heads pass on
# to later stages: observed max relative 6.8e-5 (stage 1) and 2.6e-4 (stage 2) on the head
# outputs, and a mean |Δ| of 2e-6, 1.3e-5, 9.4e-5 on the views of stages 0, 1, 2.
PROJECT_POSE_RTOL = 1e-3
PROJECT_VIEW_MEAN_ATOL = 3e-4


def rel_error(ours: Tensor | float, golden: np.ndarray | float) -> float:
    """max |ours − golden| / max |golden|, in float64."""
    ours_np = ours.detach().cpu().double().numpy() if isinstance(ours, Tensor) else np.asarray(ours, dtype=np.float64)
    golden_np = np.asarray(golden, dtype=np.float64)
    assert ours_np.shape == golden_np.shape, (ours_np.shape, golden_np.shape)
    return float(np.abs(ours_np - golden_np).max() / np.abs(golden_np).max())


def authors_name(parameter: str) -> tuple[str, str]:
    """(authors' file stem, authors' key) of an objective parameter or buffer name."""
    network, key = parameter.split(".", 1)
    parts = key.split(".")
    if network == "depth_net":
        if parts[0] == "encoder":
            return "encoder", key
        if parts[1] == "head":
            return "depth", ".".join(["decoder", "10", *parts[2:]])
        which, stage = int(parts[1].removeprefix("upconvs_")), int(parts[2])
        return "depth", ".".join(["decoder", str(2 * stage + which), *parts[3:]])
    if parts[0] == "encoder":
        return "pose_encoder", key
    return STAGE_FILES[int(parts[1])], f"net.{HEAD_LAYERS.index(parts[2])}.{parts[3]}"


def golden_batch(golden: dict[str, Any]) -> TrainBatch:
    """The golden batch in float64: colours uint8 → [0, 1], the networks see the jittered copies."""

    def image(name: str) -> Tensor:
        return torch.from_numpy(golden[name]).double() / 255

    count = golden["K"].shape[0]
    return TrainBatch(
        target=image("color_t"),
        source_before=image("color_m2"),
        source_after=image("color_p2"),
        target_aug=image("color_aug_t"),
        source_before_aug=image("color_aug_m2"),
        source_after_aug=image("color_aug_p2"),
        K=torch.from_numpy(golden["K"]),
        plane_keysets=torch.from_numpy(golden["plane_keysets"]),
        line_keysets=torch.from_numpy(golden["line_keysets"]),
        plane_valid=torch.ones(count, dtype=torch.bool),
        line_valid=torch.ones(count, dtype=torch.bool),
        flipped=torch.from_numpy(golden["flipped"]),
        jittered=torch.ones(count, dtype=torch.bool),
        index=torch.arange(count),
        epoch=torch.zeros(count, dtype=torch.int64),
    )


# The authors' arithmetic where the project deliberately differs (docs/model.md, "Deliberate differences").
def authors_project(points: Tensor, K: Tensor, T: Tensor) -> Tensor:
    camera = K @ (T[:, :3, :3] @ points.flatten(2) + T[:, :3, 3:])
    pixels = camera[:, :2] / (camera[:, 2:3] + 1e-7)
    return pixels.view(points.shape[0], 2, *points.shape[2:])


def authors_rotation(axisangle: Tensor) -> Tensor:
    angle = torch.linalg.vector_norm(axisangle, dim=1, keepdim=True)
    x, y, z = (axisangle / (angle + 1e-7)).unbind(1)
    cos, sin = torch.cos(angle[:, 0]), torch.sin(angle[:, 0])
    c = 1 - cos
    return torch.stack(
        [
            x * x * c + cos,
            x * y * c - z * sin,
            z * x * c + y * sin,
            x * y * c + z * sin,
            y * y * c + cos,
            y * z * c - x * sin,
            z * x * c - y * sin,
            y * z * c + x * sin,
            z * z * c + cos,
        ],
        dim=1,
    ).view(-1, 3, 3)


def authors_normalize_points(cam_points: Tensor, depth: Tensor) -> Tensor:
    return (cam_points / (depth.mean(dim=(1, 2, 3), keepdim=True) + 1e-7)).flatten(2)


def run_pass(export: dict[str, Any], batch: TrainBatch, *, backward: bool) -> dict[str, Any]:
    """The objective on the batch in float64, with every intermediate the golden holds.

    With `backward`: eval-mode disparity first (untouched running statistics, as the golden), then
    one train-mode forward and backward; without: the forward alone. Returns the objective,
    `disp_eval` (with backward), `depth` (DepthOutput), `features`,
    per source the pose head outputs and its ViewSynthesis, the LossResult, and the batch mean and
    variance each pose-encoder call gave its first BatchNorm, in call order.
    """
    config = ckpt.checkpoint_config(export, Path("export"))
    objective = SelfSupervisedObjective(config.model, config.loss).double()
    load_state_strict(objective.depth_net, export["depth_net"], "export: depth_net")
    load_state_strict(objective.pose_net, export["pose_net"], "export: pose_net")
    record: dict[str, Any] = {"objective": objective, "heads": [], "chains": {}, "pose_bn_stats": []}
    if backward:
        objective.eval()
        with torch.no_grad():
            record["disp_eval"] = objective.depth_net(batch.target_aug, torch.linalg.inv(batch.K)).disparity
    objective.train()

    def recorded_views(*args: Any, **kwargs: Any) -> ViewSynthesis:
        chain = synthesize_views(*args, **kwargs)
        record["chains"]["m2" if kwargs["source_before"] else "p2"] = (record["heads"], chain)
        record["heads"] = []
        return chain

    def on_bn1(module: Any, args: tuple[Tensor, ...]) -> None:
        x = args[0].detach()
        record["pose_bn_stats"].append((x.mean(dim=(0, 2, 3)), x.var(dim=(0, 2, 3), unbiased=True)))

    hooks = [
        head.register_forward_hook(lambda module, args, output: record["heads"].append(output))
        for head in objective.pose_net.heads
    ]
    hooks.append(objective.pose_net.encoder.bn1.register_forward_pre_hook(on_bn1))
    hooks.append(objective.depth_net.register_forward_hook(lambda module, args, output: record.update(depth=output)))
    hooks.append(
        objective.depth_net.encoder.register_forward_hook(
            lambda module, args, output: record.update(features=[f.detach() for f in output])
        )
    )
    with torch.set_grad_enabled(backward), pytest.MonkeyPatch.context() as patch:
        patch.setattr(training_objective, "synthesize_views", recorded_views)
        record["loss"] = objective(batch)
        if backward:
            record["loss"].total.backward()
    for hook in hooks:
        hook.remove()
    return record


@pytest.fixture(scope="module")
def golden() -> dict[str, Any]:
    return load_golden()


@pytest.fixture(scope="module")
def weights(golden: dict[str, Any]) -> dict[str, dict[str, np.ndarray]]:
    return authors_weights(golden)


@pytest.fixture(scope="module")
def export(weights: dict[str, dict[str, np.ndarray]], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("authors")
    import_authors(write_authors_folder(weights, root / "weights"), root / "model.pt")
    return ckpt.load(root / "model.pt")


@pytest.fixture(scope="module")
def aligned(golden: dict[str, Any], export: dict[str, Any]) -> dict[str, Any]:
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(geometry, "project", authors_project)
        patch.setattr(geometry, "axis_angle_to_matrix", authors_rotation)
        patch.setattr(losses, "normalize_points", authors_normalize_points)
        return run_pass(export, golden_batch(golden), backward=True)


@pytest.fixture(scope="module")
def project(golden: dict[str, Any], export: dict[str, Any]) -> dict[str, Any]:
    return run_pass(export, golden_batch(golden), backward=False)


def test_regenerated_weights_match_the_goldens_checksum(
    golden: dict[str, Any], weights: dict[str, dict[str, np.ndarray]]
) -> None:
    for model, (total, squares) in zip(golden["weights_checksum_models"], golden["weights_checksum"], strict=True):
        ours = weights_checksum(weights[str(model)])
        assert ours[0] == pytest.approx(total, rel=1e-12, abs=1e-9) and ours[1] == pytest.approx(squares, rel=1e-12)


def test_import_carries_every_authors_tensor_bit_for_bit(
    weights: dict[str, dict[str, np.ndarray]], export: dict[str, Any]
) -> None:
    used = set()
    for network in ("depth_net", "pose_net"):
        for key, tensor in export[network].items():
            model, authors_key = authors_name(f"{network}.{key}")
            assert np.array_equal(tensor.numpy(), weights[model][authors_key]), (network, key)
            used.add((model, authors_key))
    left = {(model, key) for model, state in weights.items() for key in state} - used
    assert left == {(model, f"encoder.fc.{p}") for model in ("encoder", "pose_encoder") for p in ("weight", "bias")}
    config = export["config"]
    assert config["model"]["pose_input_order"] == "temporal" and config["model"]["residual_blocks"] == 2
    assert (config["data"]["image_width"], config["data"]["image_height"]) == (320, 256)


def test_depth_network_matches_to_1e_10(golden: dict[str, Any], aligned: dict[str, Any]) -> None:
    depth = aligned["depth"]
    assert rel_error(depth.disparity, golden["disp"]) <= DEPTH_RTOL
    assert rel_error(depth.coeff, golden["coeff"]) <= FLOAT32_RTOL
    assert rel_error(aligned["disp_eval"], golden["disp_eval"]) <= FLOAT32_RTOL
    subsample = {0: 4, 1: 2, 2: 2, 3: 1, 4: 1}
    for level, feature in enumerate(aligned["features"]):
        assert rel_error(feature.mean(dim=(2, 3)), golden[f"enc_feat{level}_chan_mean"]) <= DEPTH_RTOL
        assert rel_error(feature.std(dim=(2, 3), correction=0), golden[f"enc_feat{level}_chan_std"]) <= DEPTH_RTOL
        step = subsample[level]
        name = f"enc_feat{level}" + (f"_sub{step}" if step > 1 else "")
        assert rel_error(feature[..., ::step, ::step], golden[name]) <= FLOAT32_RTOL
    bn1 = aligned["objective"].depth_net.encoder.bn1
    for stat in ("running_mean", "running_var"):
        assert rel_error(getattr(bn1, stat), golden[f"after_forward_encoder__encoder.bn1.{stat}"]) <= DEPTH_RTOL


def test_poses_views_and_losses_match_with_the_authors_arithmetic(
    golden: dict[str, Any], aligned: dict[str, Any]
) -> None:
    batch = golden_batch(golden)
    for source in SOURCES:
        heads, chain = aligned["chains"][source]
        for stage, (axisangle, translation) in enumerate(heads):
            assert rel_error(axisangle, golden[f"axisangle_s{stage}_{source}"]) <= ALIGNED_POSE_RTOL
            assert rel_error(translation, golden[f"translation_s{stage}_{source}"]) <= ALIGNED_POSE_RTOL
            assert rel_error(chain.transforms[stage], golden[f"T_s{stage}_{source}"]) <= ALIGNED_POSE_RTOL
            view = chain.synthesized[stage]
            stored = golden[f"warped_s0_{source}_sub2"] if stage == 0 else golden[f"warped_s{stage}_{source}"]
            assert rel_error(view[..., ::2, ::2] if stage == 0 else view, stored) <= FLOAT32_RTOL
            term = photometric_error(view, batch.target).mean()
            assert rel_error(term, golden[f"photometric_s{stage}_{source}"]) <= ALIGNED_LOSS_RTOL
    terms = aligned["loss"].terms
    for stage in range(3):
        assert (
            rel_error(terms[f"photometric_stage{stage}"], sum(golden[f"photometric_s{stage}_{s}"] for s in SOURCES))
            <= ALIGNED_LOSS_RTOL
        )
    for ours, theirs in (("smoothness", "smooth"), ("plane", "plane"), ("line", "line")):
        assert rel_error(terms[ours], golden[f"loss_{theirs}"]) <= ALIGNED_LOSS_RTOL
    assert rel_error(aligned["loss"].total, golden["loss_total"]) <= ALIGNED_LOSS_RTOL


def grad_projections(golden: dict[str, Any]) -> Iterator[tuple[tuple[str, str], np.ndarray]]:
    """The golden's fixed random unit vector per parameter tensor, in `grad_param_keys` order."""
    shapes = {
        (str(m), str(k)): tuple(s)
        for m, k, s in zip(golden["authors_models"], golden["authors_keys"], golden["shapes"], strict=True)
    }
    rng = np.random.RandomState(golden["meta"]["grad_projection_seed"])
    for model, key in zip(golden["grad_param_models"], golden["grad_param_keys"], strict=True):
        r = rng.standard_normal(shapes[(str(model), str(key))])
        yield (str(model), str(key)), r / np.linalg.norm(r)


def test_gradients_match_with_the_authors_arithmetic(golden: dict[str, Any], aligned: dict[str, Any]) -> None:
    index = {
        (str(m), str(k)): i
        for i, (m, k) in enumerate(zip(golden["grad_param_models"], golden["grad_param_keys"], strict=True))
    }
    directions = dict(grad_projections(golden))
    squares: dict[str, float] = {}
    compared = set()
    for name, parameter in aligned["objective"].named_parameters():
        key = authors_name(name)
        i = index[key]
        grad = parameter.grad.numpy()
        norm = golden["grad_norm"][i]
        assert not golden["grad_is_none"][i]
        assert abs(np.linalg.norm(grad) - norm) <= ALIGNED_GRAD_RTOL * norm, name
        assert abs(float((grad * directions[key]).sum()) - golden["grad_proj"][i]) <= ALIGNED_GRAD_RTOL * norm, name
        squares[key[0]] = squares.get(key[0], 0.0) + float((grad * grad).sum())
        compared.add(key)
    # Only the authors' unused classifiers (encoder.fc.*) have no gradient, and no counterpart here.
    assert {k for k, i in index.items() if golden["grad_is_none"][i]} == set(index) - compared
    for model, total in squares.items():
        assert np.sqrt(total) == pytest.approx(float(golden[f"grad_total_norm_{model}"]), rel=ALIGNED_GRAD_RTOL)


def test_pose_encoder_running_stats_differ_only_by_the_order_of_updates(
    golden: dict[str, Any], aligned: dict[str, Any]
) -> None:
    # The project runs each source's stages in turn (−2: 0, 1, 2; +2: 0, 1, 2); the authors run
    # each stage for both sources (0: −2, +2; 1: …). Replaying the six updates in their order
    # reproduces their statistics: the order is the only difference.
    stats = aligned["pose_bn_stats"]
    assert len(stats) == 6
    momentum = aligned["objective"].pose_net.encoder.bn1.momentum
    mean, var = torch.zeros_like(stats[0][0]), torch.ones_like(stats[0][1])
    for call in (0, 3, 1, 4, 2, 5):
        mean = (1 - momentum) * mean + momentum * stats[call][0]
        var = (1 - momentum) * var + momentum * stats[call][1]
    assert rel_error(mean, golden["after_forward_pose_encoder__encoder.bn1.running_mean"]) <= DEPTH_RTOL
    assert rel_error(var, golden["after_forward_pose_encoder__encoder.bn1.running_var"]) <= DEPTH_RTOL


def test_project_maths_moves_poses_and_losses_only_by_the_documented_epsilons(
    golden: dict[str, Any], project: dict[str, Any]
) -> None:
    assert rel_error(project["depth"].disparity, golden["disp"]) <= DEPTH_RTOL  # no epsilon in the depth network
    for source in SOURCES:
        heads, chain = project["chains"][source]
        # Stage 0 sees the same images: its head outputs are the authors'; only the rotation formula differs.
        assert rel_error(heads[0][0], golden[f"axisangle_s0_{source}"]) <= DEPTH_RTOL
        assert rel_error(chain.transforms[0], golden[f"T_s0_{source}"]) <= PROJECT_T0_RTOL
        for stage in (1, 2):
            assert rel_error(heads[stage][0], golden[f"axisangle_s{stage}_{source}"]) <= PROJECT_POSE_RTOL
            assert rel_error(heads[stage][1], golden[f"translation_s{stage}_{source}"]) <= PROJECT_POSE_RTOL
        views = [chain.synthesized[0][..., ::2, ::2], *chain.synthesized[1:]]
        stored = [golden[f"warped_s0_{source}_sub2"], golden[f"warped_s1_{source}"], golden[f"warped_s2_{source}"]]
        for view, theirs in zip(views, stored, strict=True):
            assert np.abs(view.numpy() - theirs).mean() <= PROJECT_VIEW_MEAN_ATOL
    terms = project["loss"].terms
    assert rel_error(terms["smoothness"], golden["loss_smooth"]) <= ALIGNED_LOSS_RTOL
    for ours, theirs in (("plane", "plane"), ("line", "line")):
        assert rel_error(terms[ours], golden[f"loss_{theirs}"]) <= PROJECT_LOSS_RTOL
    for stage in (1, 2):
        assert (
            rel_error(terms[f"photometric_stage{stage}"], sum(golden[f"photometric_s{stage}_{s}"] for s in SOURCES))
            <= PROJECT_LOSS_RTOL
        )
    assert rel_error(project["loss"].total, golden["loss_total"]) <= PROJECT_LOSS_RTOL

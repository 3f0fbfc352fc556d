"""The declarative shape check of the model's internal contracts (`indoordepth.model.shapes`)."""

from __future__ import annotations

import re

import pytest
import torch

from indoordepth.model.geometry import warp
from indoordepth.model.pose_net import PoseNet
from indoordepth.model.shapes import check_shape


def zeros(*shape: int) -> torch.Tensor:
    return torch.zeros(shape)


def test_named_dims_bind_the_sizes_and_numbers_must_match() -> None:
    assert check_shape(zeros(2, 3, 4, 5), "B 3 H W", name="target") == {"B": 2, "H": 4, "W": 5}
    with pytest.raises(ValueError, match=re.escape("target must have shape (B, 1, H, W), got (2, 3, 4, 5)")):
        check_shape(zeros(2, 3, 4, 5), "B 1 H W", name="target")


def test_a_name_used_twice_in_one_spec_must_have_one_size() -> None:
    check_shape(zeros(3, 3), "N N", name="square")
    with pytest.raises(ValueError, match=re.escape("square must have shape (N, N), got (3, 4)")):
        check_shape(zeros(3, 4), "N N", name="square")


def test_a_shared_dims_dict_makes_names_agree_across_calls_and_the_message_names_the_bound_sizes() -> None:
    dims = check_shape(zeros(2, 3, 4, 5), "B 3 H W", name="target")
    check_shape(zeros(2, 1, 4, 5), "B 1 H W", name="depth", dims=dims)
    message = "view must have shape (B, 3, H, W) with B=2, H=4, W=5, got (2, 3, 4, 6)"
    with pytest.raises(ValueError, match=re.escape(message)):
        check_shape(zeros(2, 3, 4, 6), "B 3 H W", name="view", dims=dims)


def test_new_names_join_the_shared_dict_only_when_the_check_passes() -> None:
    dims = check_shape(zeros(2, 3), "B 3", name="axisangle")
    with pytest.raises(ValueError):
        check_shape(zeros(2, 7, 4), "B K 3", name="keysets", dims=dims)
    assert dims == {"B": 2}
    assert check_shape(zeros(2, 7), "B K", name="values", dims=dims) is dims
    assert dims == {"B": 2, "K": 7}


@pytest.mark.parametrize("shape", [(3, 3), (2, 3, 3), (4, 2, 3, 3)])
def test_a_star_matches_any_number_of_dims_including_none(shape: tuple[int, ...]) -> None:
    check_shape(zeros(*shape), "* 3 3", name="K")
    check_shape(zeros(*shape), "* 3", name="K")
    check_shape(zeros(3, *shape), "N *", name="stack")


def test_a_star_does_not_stand_for_the_named_dims() -> None:
    with pytest.raises(ValueError, match=re.escape("K must have shape (*, 3, 3), got (3,)")):
        check_shape(zeros(3), "* 3 3", name="K")
    with pytest.raises(ValueError, match=re.escape("T must have shape (*, 4, 4), got (2, 3, 3)")):
        check_shape(zeros(2, 3, 3), "* 4 4", name="T")


def test_alternatives_accept_either_shape_and_the_message_lists_them_all() -> None:
    dims = {"B": 2, "K": 5}
    check_shape(zeros(2), "B | B K", name="keyset_valid", dims=dims)
    check_shape(zeros(2, 5), "B | B K", name="keyset_valid", dims=dims)
    message = "keyset_valid must have shape (B) with B=2 or (B, K) with B=2, K=5, got (2, 4)"
    with pytest.raises(ValueError, match=re.escape(message)):
        check_shape(zeros(2, 4), "B | B K", name="keyset_valid", dims=dims)


def test_the_number_of_dims_must_match() -> None:
    with pytest.raises(ValueError, match=re.escape("image must have shape (B, 3, H, W), got (3, 4, 5)")):
        check_shape(zeros(3, 4, 5), "B 3 H W", name="image")
    with pytest.raises(ValueError, match=re.escape("scalar must have shape (B), got ()")):
        check_shape(torch.tensor(1.0), "B", name="scalar")


@pytest.mark.parametrize("spec", ["B 3.5", "* B *", "B-1", ""])
def test_a_malformed_spec_is_a_bug_of_the_caller(spec: str) -> None:
    with pytest.raises(ValueError, match="malformed shape spec"):
        check_shape(zeros(2, 3), spec, name="x")


def test_a_mismatch_is_a_plain_value_error_for_the_traceback() -> None:
    with pytest.raises(ValueError) as raised:
        check_shape(zeros(2), "B 3", name="x")
    assert type(raised.value) is ValueError


def test_the_model_names_the_tensor_whose_shape_is_wrong() -> None:
    K = torch.eye(3).expand(2, 3, 3)
    image, depth = zeros(2, 3, 32, 48), torch.ones(2, 1, 32, 49)
    message = "depth must have shape (B, 1, H, W) with B=2, H=32, W=48, got (2, 1, 32, 49)"
    with pytest.raises(ValueError, match=re.escape(message)):
        warp(image, depth, torch.eye(4).expand(2, 4, 4), K, K)
    with pytest.raises(ValueError, match=re.escape("view must have shape (B, 3, H, W) with B=2, H=64, W=64, got")):
        PoseNet(num_residual_blocks=0)(zeros(2, 3, 64, 64), zeros(2, 3, 64, 32), 0, source_before=True)

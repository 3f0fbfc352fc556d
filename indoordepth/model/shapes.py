"""One declarative check of tensor shapes, for the model's internal contracts (after kornia's KORNIA_CHECK_SHAPE).

A spec names the dimensions, separated by spaces: a number must match exactly; a name (B, H, W, …)
binds the size it first meets and must match it afterwards, within the spec and across the calls
that share one `dims` dictionary; "*" stands for any number of dimensions, at most once per spec.
Alternatives are separated by "|": "B | B K" accepts (B,) and (B, K).

A mismatch is a bug in the calling code, so it raises ValueError (never a user-facing error class)
with the tensor's name, the expected shape and the sizes bound before, and the actual shape:
"view must have shape (B, 3, H, W) with B=2, H=64, W=96, got (2, 3, 64, 80)".
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor

ANY_DIMS = "*"


def _tokens(spec: str) -> list[str]:
    """The dimension tokens of one alternative; a malformed spec is a bug of its caller."""
    tokens = spec.split()
    known = all(t == ANY_DIMS or t.isdecimal() or t.isidentifier() for t in tokens)
    if not tokens or tokens.count(ANY_DIMS) > 1 or not known:
        raise ValueError(f"malformed shape spec {spec!r}")
    return tokens


def _match(shape: Sequence[int], tokens: list[str], dims: dict[str, int]) -> dict[str, int] | None:
    """The names bound by matching shape against tokens on top of dims, or None if it does not match."""
    if ANY_DIMS in tokens:
        star = tokens.index(ANY_DIMS)
        tail = len(tokens) - star - 1
        if len(shape) < len(tokens) - 1:
            return None
        shape = [*shape[:star], *shape[len(shape) - tail :]]
        tokens = tokens[:star] + tokens[star + 1 :]
    if len(shape) != len(tokens):
        return None
    bound = dict(dims)
    for size, token in zip(shape, tokens, strict=True):
        expected = int(token) if token.isdecimal() else bound.setdefault(token, size)
        if size != expected:
            return None
    return bound


def _describe(tokens: list[str], dims: dict[str, int]) -> str:
    """A spec as a shape, with the sizes already bound: "(B, 3, H, W) with B=2"."""
    bound = [f"{t}={dims[t]}" for t in dict.fromkeys(tokens) if t in dims]
    return "(" + ", ".join(tokens) + ")" + (" with " + ", ".join(bound) if bound else "")


def check_shape(x: Tensor, spec: str, *, name: str, dims: dict[str, int] | None = None) -> dict[str, int]:
    """Raise ValueError unless x's shape matches spec; return `dims` with the spec's names bound.

    dims: the sizes named by earlier checks, updated in place on success (pass one dictionary to
    several calls to make their names agree); None starts afresh.
    """
    dims = {} if dims is None else dims
    alternatives = [_tokens(alternative) for alternative in spec.split("|")]
    for tokens in alternatives:
        bound = _match(tuple(x.shape), tokens, dims)
        if bound is not None:
            dims.update(bound)
            return dims
    expected = " or ".join(_describe(tokens, dims) for tokens in alternatives)
    raise ValueError(f"{name} must have shape {expected}, got {tuple(x.shape)}")

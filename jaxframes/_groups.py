"""The groups that optimisers move by right retractions, keyed by the names users give them
(`optim`'s and `lsq`'s `kinds`): the trailing shape of an element, its tangent dimension and
its `retract(x, delta) = x @ exp(delta)`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from . import _planar, _se3, _sim3, _so3

__all__ = ["GROUPS", "KINDS", "Group"]


@dataclasses.dataclass(frozen=True)
class Group:
    shape: tuple[int, int]
    dim: int
    retract: Callable


GROUPS = {
    "se3": Group((4, 4), 6, _se3.retract),
    "so3": Group((3, 3), 3, _so3.retract),
    "sim3": Group((4, 4), 7, _sim3.retract),
    "se2": Group((3, 3), 3, _planar.se2_retract),
    "so2": Group((2, 2), 1, _planar.so2_retract),
}

#: Every kind and its tangent dimension (None for "euclidean": the array's own shape).
KINDS: dict[str, int | None] = {**{k: g.dim for k, g in GROUPS.items()}, "euclidean": None}

"""Named frames: a tree of frames whose edges are array-valued transforms (a pytree).

`FrameGraph({("world", "camera"): T_world_camera, ("world", "robot"): T_world_robot, ...})`
stores each edge `(parent, child)` as `T_parent_child`. The tree structure (the names) is static
pytree metadata and the transforms are the leaves, so a graph can be passed through `jax.jit`,
`jax.grad` and `jax.vmap`, and `graph.transform("camera", "robot")` composes `T_camera_robot`
along the path through the nearest common ancestor, differentiably with respect to every edge.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._frames import _frame_arg, compose, invert, invert_rigid

__all__ = ["FrameGraph"]


@jax.tree_util.register_pytree_node_class
class FrameGraph:
    """A forest of named frames with `(..., 4, 4)` transforms on its edges.

    Args:
      edges: a mapping `(parent, child) -> T_parent_child` (frame names are strings). Each
        child has exactly one parent; the edges must not form a cycle. Transforms may carry
        leading batch axes, which broadcast against each other when composed.
      rigid: if true, the edges are rigid and are inverted with `invert_rigid` (cheaper);
        otherwise with `invert`, exact for any invertible 3x3 block.

    Raises:
      ValueError: for a non-string or empty name, an edge from a frame to itself, a child with
        two parents, a cycle, or a transform whose shape is not (..., 4, 4).
      TypeError: for a complex or boolean transform.
    """

    def __init__(self, edges: Mapping[tuple[str, str], ArrayLike], *, rigid: bool = False):
        parents: dict[str, str] = {}
        transforms = []
        for key, T in edges.items():
            if not (isinstance(key, tuple) and len(key) == 2):
                raise ValueError(f"edges are keyed by (parent, child) name pairs, got {key!r}")
            parent, child = key
            for name in key:
                if not isinstance(name, str) or not name:
                    raise ValueError(f"frame names must be non-empty strings, got {name!r}")
            if parent == child:
                raise ValueError(f"edge {key!r} connects frame {parent!r} to itself")
            if child in parents:
                raise ValueError(
                    f"frame {child!r} has two parents, {parents[child]!r} and {parent!r}: "
                    "each frame is defined relative to exactly one other"
                )
            parents[child] = parent
            transforms.append(_frame_arg(T, f"edges[{key!r}]"))
        for start in parents:  # following parents from any frame must reach a root
            seen = [start]
            frame = start
            while frame in parents:
                frame = parents[frame]
                if frame in seen:
                    # Listed parent -> child, the direction of the edges.
                    cycle = " -> ".join(reversed(seen[seen.index(frame) :] + [frame]))
                    raise ValueError(f"the edges (parent, child) form a cycle: {cycle}")
                seen.append(frame)
        self._keys = tuple(edges)
        self._transforms = tuple(transforms)
        self._parents = parents
        self._rigid = bool(rigid)

    # -- pytree protocol: the names are static, the transforms are leaves -------------------
    def tree_flatten(self):
        return self._transforms, (self._keys, self._rigid)

    @classmethod
    def tree_unflatten(cls, aux, transforms):
        keys, rigid = aux
        graph = object.__new__(cls)
        graph._keys, graph._transforms, graph._rigid = keys, tuple(transforms), rigid
        graph._parents = {child: parent for parent, child in keys}
        return graph

    # -- queries ------------------------------------------------------------------------------
    @property
    def frames(self) -> tuple[str, ...]:
        """Every frame name, in order of first appearance in the edges."""
        names: dict[str, None] = {}
        for parent, child in self._keys:
            names.setdefault(parent)
            names.setdefault(child)
        return tuple(names)

    @property
    def edges(self) -> dict[tuple[str, str], jax.Array]:
        """The edges `(parent, child) -> T_parent_child`, as given."""
        return dict(zip(self._keys, self._transforms, strict=True))

    def path(self, target: str, source: str) -> tuple[str, ...]:
        """The frames from `source` to `target` through their nearest common ancestor."""
        up_source, up_target, common = self._meeting(target, source)
        down = up_target[: up_target.index(common)]
        return tuple(up_source[: up_source.index(common) + 1]) + tuple(reversed(down))

    def transform(self, target: str, source: str) -> jax.Array:
        """`T_target_source`: maps coordinates in frame `source` to frame `target`.

        Composes `inv(T_lca_target) @ T_lca_source`, with `T_lca_x` the product of the edges
        from the nearest common ancestor down to `x`: one inverse, whatever the path. The
        identity (of the edges' dtype) for `target == source`.

        Raises:
          ValueError: for an unknown frame (the message lists the known ones) or frames in
            different trees of the forest.
        """
        up_source, up_target, common = self._meeting(target, source)
        T_common_source = self._down(common, up_source)
        T_common_target = self._down(common, up_target)
        if T_common_target is None:
            return self._identity() if T_common_source is None else T_common_source
        inverse = invert_rigid if self._rigid else invert
        T_target_common = inverse(T_common_target)
        if T_common_source is None:
            return T_target_common
        return compose(T_target_common, T_common_source)

    def _meeting(self, target: str, source: str) -> tuple[list[str], list[str], str]:
        """Both frames' ancestries and their nearest common ancestor."""
        up_source, up_target = self._ancestry(source), self._ancestry(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            raise ValueError(
                f"frames {target!r} and {source!r} are not connected: their roots are "
                f"{up_target[-1]!r} and {up_source[-1]!r}"
            )
        return up_source, up_target, common

    def _ancestry(self, frame: str) -> list[str]:
        """`frame`, its parent, ..., its root."""
        if frame not in self.frames:
            raise ValueError(f"unknown frame {frame!r}; the frames are {list(self.frames)}")
        chain = [frame]
        while chain[-1] in self._parents:
            chain.append(self._parents[chain[-1]])
        return chain

    def _down(self, ancestor: str, chain: list[str]) -> jax.Array | None:
        """`T_ancestor_frame` for `chain = [frame, ..., ancestor, ...]`; None if equal."""
        edges = self.edges
        T = None
        for child, parent in zip(chain, chain[1:], strict=False):
            if child == ancestor:
                break
            edge = edges[(parent, child)]
            T = edge if T is None else compose(edge, T)
        return T

    def _identity(self) -> jax.Array:
        dtype = self._transforms[0].dtype if self._transforms else jnp.float32
        return jnp.eye(4, dtype=dtype)

    def __repr__(self) -> str:
        edges = ", ".join(f"{p}->{c} {tuple(T.shape)}" for (p, c), T in self.edges.items())
        return f"FrameGraph({edges})"

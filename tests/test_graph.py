"""Tests of `jaxframes.FrameGraph` against float64 NumPy products along hand-derived paths."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _samples import assert_close, general_frames, rigid_frames

import jaxframes as jf

# A 10-frame tree, depth 4:            world
#                               /        |        \
#                           robot      camera0    marker
#                          /     \        |
#                       base     lidar  camera1
#                      /    \
#                   arm    wheel
#                    |
#                  tool
EDGES = [
    ("world", "robot"),
    ("world", "camera0"),
    ("world", "marker"),
    ("robot", "base"),
    ("robot", "lidar"),
    ("camera0", "camera1"),
    ("base", "arm"),
    ("base", "wheel"),
    ("arm", "tool"),
]
FRAMES = ["world", "robot", "camera0", "marker", "base", "lidar", "camera1", "arm", "wheel", "tool"]
PARENT = {child: parent for parent, child in EDGES}


def _T_world(frame, T):
    """Float64 NumPy `T_world_frame` by walking up the tree."""
    M = np.eye(4)
    while frame != "world":
        M = T[(PARENT[frame], frame)] @ M
        frame = PARENT[frame]
    return M


def _edges(rng, kind="rigid"):
    make = rigid_frames if kind == "rigid" else general_frames
    return {edge: make(rng, 1)[0] for edge in EDGES}


@pytest.mark.parametrize("rigid", [True, False])
def test_every_pair_of_a_ten_frame_tree(rigid):
    rng = np.random.default_rng(0)
    T = _edges(rng, "rigid" if rigid else "general")
    graph = jf.FrameGraph(T, rigid=rigid)
    assert set(graph.frames) == set(FRAMES)
    pairs = list(itertools.product(FRAMES, FRAMES))
    assert len(pairs) == 100
    for target, source in pairs:
        expected = np.linalg.inv(_T_world(target, T)) @ _T_world(source, T)
        got = np.asarray(graph.transform(target, source))
        assert_close(got, expected, atol=1e-11, rtol=1e-11, err_msg=f"{target} <- {source}")


def test_paths_go_through_the_nearest_common_ancestor():
    graph = jf.FrameGraph(_edges(np.random.default_rng(1)))
    assert graph.path("wheel", "tool") == ("tool", "arm", "base", "wheel")
    assert graph.path("camera1", "lidar") == ("lidar", "robot", "world", "camera0", "camera1")
    assert graph.path("world", "tool") == ("tool", "arm", "base", "robot", "world")
    assert graph.path("arm", "arm") == ("arm",)


def test_jit_and_gradients_match_finite_differences():
    rng = np.random.default_rng(2)
    T = _edges(rng)
    p = rng.normal(size=3)

    @jax.jit
    def f(graph):
        # A point of the tool, seen from camera1: depends on 7 of the 9 edges.
        return jnp.sum(jf.apply(graph.transform("camera1", "tool"), p) ** 2)

    graph = jf.FrameGraph(T)
    grads = jax.grad(f)(graph)
    assert isinstance(grads, jf.FrameGraph) and grads.frames == graph.frames
    h = 1e-6
    for edge in EDGES:
        g = np.asarray(grads.edges[edge])
        fd = np.zeros((4, 4))
        for i, j in itertools.product(range(3), range(4)):
            plus, minus = dict(T), dict(T)
            plus[edge] = T[edge].copy()
            minus[edge] = T[edge].copy()
            plus[edge][i, j] += h
            minus[edge][i, j] -= h
            fd[i, j] = (f(jf.FrameGraph(plus)) - f(jf.FrameGraph(minus))) / (2 * h)
        assert_close(g[:3], fd[:3], atol=1e-6, rtol=1e-6, err_msg=str(edge))
    # Edges off the path get exactly zero gradient.
    assert np.all(np.asarray(grads.edges[("world", "marker")]) == 0)
    assert np.all(np.asarray(grads.edges[("base", "wheel")]) == 0)


def test_batched_edges_broadcast_and_vmap():
    rng = np.random.default_rng(3)
    T = _edges(rng)
    trajectory = rigid_frames(rng, 5)  # a moving robot: (5, 4, 4)
    batched = dict(T)
    batched[("world", "robot")] = trajectory
    graph = jf.FrameGraph(batched)
    out = np.asarray(graph.transform("camera0", "tool"))
    assert out.shape == (5, 4, 4)
    for k in range(5):
        single = dict(T)
        single[("world", "robot")] = trajectory[k]
        assert_close(out[k], np.asarray(jf.FrameGraph(single).transform("camera0", "tool")), 1e-12)
    vmapped = jax.vmap(lambda g: g.transform("camera0", "tool"))(
        jf.FrameGraph({e: np.broadcast_to(v, (5, 4, 4)) for e, v in batched.items()})
    )
    assert_close(np.asarray(vmapped), out, 1e-12)


def test_float32_stays_float32():
    T = {e: v.astype(np.float32) for e, v in _edges(np.random.default_rng(4)).items()}
    graph = jf.FrameGraph(T)
    assert graph.transform("tool", "camera1").dtype == jnp.float32
    assert graph.transform("tool", "tool").dtype == jnp.float32


def test_bad_graphs_and_frames():
    T = _edges(np.random.default_rng(5))
    eye = np.eye(4)
    cycle = "cycle: (a -> b -> c -> a|b -> c -> a -> b|c -> a -> b -> c)"
    with pytest.raises(ValueError, match=cycle):
        jf.FrameGraph({("a", "b"): eye, ("b", "c"): eye, ("c", "a"): eye})
    with pytest.raises(ValueError, match="'b' has two parents, 'a' and 'c'"):
        jf.FrameGraph({("a", "b"): eye, ("c", "b"): eye})
    with pytest.raises(ValueError, match="connects frame 'a' to itself"):
        jf.FrameGraph({("a", "a"): eye})
    with pytest.raises(ValueError, match="non-empty strings"):
        jf.FrameGraph({("a", 3): eye})
    with pytest.raises(ValueError, match=r"edges\[\('a', 'b'\)\].*\(3, 3\)"):
        jf.FrameGraph({("a", "b"): np.eye(3)})
    with pytest.raises(TypeError, match=r"edges\[\('a', 'b'\)\]"):
        jf.FrameGraph({("a", "b"): np.eye(4, dtype=complex)})
    graph = jf.FrameGraph(T)
    with pytest.raises(ValueError, match="unknown frame 'gripper'.*'tool'"):
        graph.transform("gripper", "world")
    forest = jf.FrameGraph({**T, ("map", "odom"): eye})
    with pytest.raises(ValueError, match="'odom' and 'tool' are not connected.*'map' and 'world'"):
        jax.jit(lambda g: g.transform("odom", "tool"))(forest)

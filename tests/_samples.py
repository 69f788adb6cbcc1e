"""Shared sample generators, tolerances and comparison helpers for the test suite.

References are computed in float64 NumPy/SciPy (or mpmath where float64 is not enough), never
with jaxframes itself.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# The delicate rotation angles every SO(3)/SE(3) function is tested at.
DELICATE_ANGLES = (0.0, 1e-12, 1e-8, 1e-4, 1e-2, 0.5, np.pi / 2, np.pi - 1e-6, np.pi)

# Accuracy floors of the core issue: float64 within 1e-12, float32 within 2e-6.
TOLERANCE = {np.dtype(np.float64): 1e-12, np.dtype(np.float32): 2e-6}

DTYPES = (np.float64, np.float32)

# Batch shapes used by broadcasting tests, with a pair that broadcasts to (3, 5, 2).
BATCH_SHAPES = ((), (1,), (3, 1, 2))
BROADCAST_PAIR = ((3, 1, 2), (1, 5, 1))


def tol(dtype) -> float:
    return TOLERANCE[np.dtype(dtype)]


def unit_vectors(rng: np.random.Generator, shape=()) -> np.ndarray:
    v = rng.normal(size=tuple(shape) + (3,))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotvecs(rng: np.random.Generator, n: int, kind: str = "uniform") -> np.ndarray:
    """(n, 3) float64 rotation vectors of one kind.

    kinds: "uniform" (angle uniform in [0, pi]), "tiny" (angle in [0, 1e-6]), "small"
    (angle in [1e-6, 0.2]), "near_pi" (angle in [pi - 1e-3, pi]), "delicate" (the
    DELICATE_ANGLES, cycled), "large" (angle in [pi, 3 pi], not canonical).
    """
    axes = unit_vectors(rng, (n,))
    if kind == "uniform":
        angles = rng.uniform(0, np.pi, n)
    elif kind == "tiny":
        angles = rng.uniform(0, 1e-6, n)
    elif kind == "small":
        angles = rng.uniform(1e-6, 0.2, n)
    elif kind == "near_pi":
        angles = np.pi - rng.uniform(0, 1e-3, n)
    elif kind == "delicate":
        angles = np.resize(np.asarray(DELICATE_ANGLES), n)
    elif kind == "large":
        angles = rng.uniform(np.pi, 3 * np.pi, n)
    else:
        raise ValueError(kind)
    return axes * angles[:, None]


SAMPLE_KINDS = ("uniform", "tiny", "small", "near_pi", "delicate")


def rotation_matrices(rng: np.random.Generator, n: int, kind: str = "uniform") -> np.ndarray:
    """(n, 3, 3) float64 rotation matrices by the Rodrigues formula in float64 NumPy."""
    return rodrigues(rotvecs(rng, n, kind))


def skew_np(w) -> np.ndarray:
    """(..., 3, 3) float64 cross-product matrices of (..., 3) vectors (NumPy reference)."""
    w = np.asarray(w, dtype=np.float64)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    return K - np.swapaxes(K, -1, -2)


def rodrigues(phi: np.ndarray) -> np.ndarray:
    """Float64 NumPy reference for so3.exp (independent of jaxframes)."""
    phi = np.asarray(phi, dtype=np.float64)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = skew_np(phi)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(theta < 1e-4, 1 - theta**2 / 6 + theta**4 / 120, np.sin(theta) / theta)
        b = np.where(
            theta < 1e-4,
            0.5 - theta**2 / 24 + theta**4 / 720,
            2 * np.sin(theta / 2) ** 2 / theta**2,
        )
    return np.eye(3) + a * K + b * (K @ K)


def rigid_frames(rng: np.random.Generator, n: int, kind: str = "uniform", scale=10.0):
    """(n, 4, 4) float64 rigid frames with rotations of `kind` and translations ~ N(0, scale)."""
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = rotation_matrices(rng, n, kind)
    T[:, :3, 3] = rng.normal(scale=scale, size=(n, 3))
    T[:, 3, 3] = 1
    return T


def general_frames(rng: np.random.Generator, n: int, scale=10.0):
    """(n, 4, 4) float64 frames with random, skewed, well-conditioned 3x3 blocks."""
    T = rigid_frames(rng, n, scale=scale)
    T[:, :3, :3] = T[:, :3, :3] @ (np.eye(3) + 0.3 * rng.normal(size=(n, 3, 3)))
    return T


def assert_close(actual, expected, atol, rtol=0.0, err_msg=""):
    np.testing.assert_allclose(
        np.asarray(actual, dtype=np.float64),
        np.asarray(expected, dtype=np.float64),
        atol=atol,
        rtol=rtol,
        err_msg=err_msg,
    )


def assert_quaternions_close(actual, expected, atol, err_msg=""):
    """Sign-invariant comparison: q and -q are the same rotation."""
    a = np.asarray(actual, dtype=np.float64)
    e = np.asarray(expected, dtype=np.float64)
    sign = np.where(np.sum(a * e, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose(a, sign * e, atol=atol, err_msg=err_msg)


def assert_finite(tree, err_msg=""):
    for leaf in jax.tree_util.tree_leaves(tree):
        assert np.all(np.isfinite(np.asarray(leaf))), f"non-finite values {err_msg}: {leaf}"


def finite_difference_jacobian(f, x, h=1e-6):
    """Central-difference Jacobian of f at x (float64), shape f(x).shape + x.shape."""
    x = np.asarray(x, dtype=np.float64)
    fx = np.asarray(f(jnp.asarray(x)))
    jac = np.zeros(fx.shape + x.shape)
    for idx in np.ndindex(x.shape):
        dx = np.zeros_like(x)
        dx[idx] = h
        jac[(...,) + idx] = (
            np.asarray(f(jnp.asarray(x + dx))) - np.asarray(f(jnp.asarray(x - dx)))
        ) / (2 * h)
    return jac

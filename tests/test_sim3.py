"""`sim3` against `scipy.linalg.expm` and mpmath (exp, log, Jacobians), GTSAM's `Similarity3`
(compose, inverse, transformFrom through converted matrices) and finite differences, at random
tangents and at the delicate points: angle 0 and pi, log scale 0 +- 1e-8, both small at once."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
import scipy.linalg

import jaxframes as jf

_TOLERANCE = {np.float64: 1e-12, np.float32: 2e-6}


def _hat(xi: np.ndarray) -> np.ndarray:
    v, w, sigma = xi[:3], xi[3:6], xi[6]
    M = np.zeros((4, 4))
    M[:3, :3] = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    M[:3, :3] += sigma * np.eye(3)
    M[:3, 3] = v
    return M


def _mp_expm(xi: np.ndarray) -> np.ndarray:
    """The matrix exponential of hat(xi) with 40 digits."""
    with mpmath.workdps(40):
        return np.array(mpmath.expm(mpmath.matrix(_hat(xi).tolist())).tolist(), dtype=float)


def _axis(rng, n):
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _delicate(rng) -> np.ndarray:
    """Every pairing of delicate angles (0, 1e-9, 1e-4, near and at pi) with delicate log
    scales (0, +-1e-8, +-1e-4, the series' edge |z| = 1, large)."""
    angles = [0.0, 1e-9, 1e-4, 0.5, 0.999, 1.0, 2.0, np.pi - 1e-6, np.pi]
    sigmas = [0.0, 1e-8, -1e-8, 1e-4, -1e-4, 0.6, -0.8, 1.0, -1.0, 3.0, -5.0]
    rows = []
    for theta in angles:
        for sigma in sigmas:
            (axis,) = _axis(rng, 1)
            rows.append(np.r_[rng.normal(size=3) * 2, theta * axis, sigma])
    return np.array(rows)


def _random(rng, n) -> np.ndarray:
    theta = rng.uniform(0, np.pi, n)
    sigma = rng.uniform(-3, 3, n) * rng.choice([1e-6, 1e-2, 1.0], n)
    return np.column_stack([rng.normal(size=(n, 3)) * 3, theta[:, None] * _axis(rng, n), sigma])


def _relative_max(a, b):
    return np.max(np.abs(a - b), axis=(-2, -1)) / np.maximum(1, np.max(np.abs(b), axis=(-2, -1)))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_exp_is_the_matrix_exponential(dtype):
    """Against `scipy.linalg.expm` on 3000 random tangents and against 40-digit mpmath at the
    delicate points (scipy's own error reaches 3e-13 there); relative to the matrix's size."""
    rng = np.random.default_rng(0)
    xi = _random(rng, 3000)
    S = np.asarray(jf.sim3.exp(xi.astype(dtype)))
    assert S.dtype == dtype
    expm = np.stack([scipy.linalg.expm(_hat(x)) for x in xi])
    assert np.max(_relative_max(S, expm)) < _TOLERANCE[dtype]
    delicate = _delicate(rng)
    S = np.asarray(jf.sim3.exp(delicate.astype(dtype)))
    reference = np.stack([_mp_expm(x) for x in delicate])
    tolerance = 1e-14 if dtype == np.float64 else _TOLERANCE[dtype]
    assert np.max(_relative_max(S, reference)) < tolerance


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_log_inverts_exp(dtype):
    """`log` of the 40-digit exponential gives the tangent back (angles below pi; at pi the
    exponential of the result is compared, either sign of omega being right)."""
    rng = np.random.default_rng(1)
    xi = np.concatenate([_delicate(rng), _random(rng, 300)])
    reference = np.stack([_mp_expm(x) for x in xi])
    logs = np.asarray(jf.sim3.log(reference.astype(dtype)))
    assert logs.dtype == dtype
    inside = np.linalg.norm(xi[:, 3:6], axis=1) < np.pi - 1e-3
    scale = np.maximum(1, np.abs(xi[inside]).max(axis=1, keepdims=True))
    assert np.max(np.abs(logs[inside] - xi[inside]) / scale) < _TOLERANCE[dtype]
    again = np.asarray(jf.sim3.exp(logs.astype(np.float64)))
    assert np.max(_relative_max(again, reference)) < _TOLERANCE[dtype]


def test_group_operations_equal_gtsam_similarity3():
    """GTSAM stores `[[R, t_g], [0, 1 / s]]` and maps `p` to `s (R p + t_g)`; the same
    similarity here is that matrix times `s`: `[[s R, s t_g], [0, 1]]`."""
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(2)
    xi = _random(rng, 30)
    S = np.asarray(jf.sim3.exp(xi))

    def to_gtsam(M):
        s = float(np.asarray(jf.sim3.scale(M)))
        R = np.asarray(jf.sim3.rotation(M))
        return gtsam.Similarity3(gtsam.Rot3(R), M[:3, 3] / s, s)

    def from_gtsam(similarity):
        M = similarity.matrix()
        return M / M[3, 3]

    for k in range(len(S)):
        a, b = to_gtsam(S[k]), to_gtsam(S[-1 - k])
        np.testing.assert_allclose(from_gtsam(a), S[k], atol=1e-12)
        composed = np.asarray(jf.compose(S[k], S[-1 - k]))
        np.testing.assert_allclose(composed, from_gtsam(a.compose(b)), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(jf.sim3.invert(S[k])), from_gtsam(a.inverse()), rtol=1e-12, atol=1e-12
        )
        p = rng.normal(size=3) * 5
        np.testing.assert_allclose(
            np.asarray(jf.apply(S[k], p)), a.transformFrom(p), rtol=1e-12, atol=1e-12
        )


def _ad(xi: np.ndarray) -> np.ndarray:
    """`ad(xi) = [[hat(omega) + sigma I, hat(v), -v], [0, hat(omega), 0], [0, 0, 0]]`."""
    v, w = xi[:3], xi[3:6]
    ad = np.zeros((7, 7))
    ad[:3, :3] = _hat(np.r_[0, 0, 0, w, xi[6]])[:3, :3]
    ad[:3, 3:6] = _hat(np.r_[0, 0, 0, v, 0])[:3, :3]
    ad[:3, 6] = -v
    ad[3:6, 3:6] = _hat(np.r_[0, 0, 0, w, 0])[:3, :3]
    return ad


def _phi1_of_ad(xi: np.ndarray) -> np.ndarray:
    """The left Jacobian `sum_n ad(xi)^n / (n + 1)!`: the upper-right block of the exponential
    of `[[ad, I], [0, 0]]`."""
    big = np.zeros((14, 14))
    big[:7, :7], big[:7, 7:] = _ad(xi), np.eye(7)
    return scipy.linalg.expm(big)[:7, 7:]


def test_adjoint_is_the_exponential_of_the_bracket():
    """`ad` is the Lie bracket in coordinates, `vee([hat(x), hat(y)]) = ad(x) y`; `Ad(exp(x))
    = expm(ad(x))` and `Ad(S) y = vee(S hat(y) S^-1)`."""
    rng = np.random.default_rng(3)
    for x, y in zip(_random(rng, 10), _random(rng, 10)):
        X, Y = _hat(x), _hat(y)
        np.testing.assert_allclose(np.asarray(jf.sim3.vee(X @ Y - Y @ X)), _ad(x) @ y, atol=1e-12)
        S = np.asarray(jf.sim3.exp(x))
        Ad = np.asarray(jf.sim3.adjoint(S))
        np.testing.assert_allclose(Ad, scipy.linalg.expm(_ad(x)), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(
            Ad @ y, np.asarray(jf.sim3.vee(S @ Y @ np.linalg.inv(S))), atol=1e-11
        )


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_jacobians_equal_the_series_of_ad_and_finite_differences(dtype):
    rng = np.random.default_rng(4)
    xi = np.concatenate([_delicate(rng)[::3], _random(rng, 20)])
    xi = xi[np.linalg.norm(xi[:, 3:6], axis=1) < np.pi - 1e-3]
    Jl = np.asarray(jf.sim3.left_jacobian(xi.astype(dtype)))
    Jr = np.asarray(jf.sim3.right_jacobian(xi.astype(dtype)))
    assert Jl.dtype == dtype and Jl.shape == (len(xi), 7, 7)
    reference = np.stack([_phi1_of_ad(x) for x in xi])
    tolerance = _TOLERANCE[dtype] * 10
    assert np.max(_relative_max(Jl, reference)) < tolerance
    assert np.max(_relative_max(Jr, np.stack([_phi1_of_ad(-x) for x in xi]))) < tolerance
    if dtype == np.float64:
        # exp(xi + h d) ~= exp(xi) @ exp(Jr(xi) h d): central differences of local.
        h = 1e-6
        for k in range(0, len(xi), 4):
            S = np.asarray(jf.sim3.exp(xi[k]))
            numeric = np.stack(
                [
                    (
                        np.asarray(jf.sim3.local(S, jf.sim3.exp(xi[k] + h * d)))
                        - np.asarray(jf.sim3.local(S, jf.sim3.exp(xi[k] - h * d)))
                    )
                    / (2 * h)
                    for d in np.eye(7)
                ],
                axis=-1,
            )
            np.testing.assert_allclose(Jr[k], numeric, atol=1e-7 * max(1, np.abs(Jr[k]).max()))


# Angle 0, log scale 0, both tiny, the series' edge and near pi.
_GRADIENT_POINTS = np.array(
    [
        [0.3, -0.2, 0.5, 0.0, 0.0, 0.0, 0.0],
        [0.3, -0.2, 0.5, 1e-9, -2e-9, 1e-9, 1e-8],
        [0.3, -0.2, 0.5, 0.0, 0.0, 0.0, -1e-8],
        [0.3, -0.2, 0.5, 1e-5, 0.0, 0.0, 0.0],
        [1.0, 2.0, -1.0, 0.6, 0.0, 0.8, 1e-9],  # |z| = 1 from the angle alone
        [1.0, 2.0, -1.0, 0.0, 0.0, 0.0, 1.0],  # |z| = 1 from the scale alone
        [1.0, 2.0, -1.0, 0.3, 0.4, 0.0, 0.8],
        [1.0, 2.0, -1.0, 0.0, 0.0, np.pi - 1e-4, -2.0],
        [-5.0, 0.5, 2.0, 1.2, -0.7, 0.4, 2.5],
    ]
)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_gradients_are_finite_and_match_finite_differences(dtype):
    """The Jacobians of exp and log by autodiff at angle 0, log scale 0, both tiny, the series'
    edge and near pi: finite in both dtypes, equal to central differences in float64."""
    points = _GRADIENT_POINTS
    h = 1e-6
    exp_jacobian = jax.jit(jax.jacfwd(jf.sim3.exp))  # compiled once for the nine points
    log_jacobian = jax.jit(jax.jacfwd(jf.sim3.log))
    for xi in points.astype(dtype):
        J = np.asarray(exp_jacobian(jnp.asarray(xi)))
        S = jf.sim3.exp(jnp.asarray(xi))
        G = np.asarray(log_jacobian(S))
        assert np.isfinite(J).all() and np.isfinite(G).all(), xi
        if dtype != np.float64:
            continue
        numeric = np.stack(
            [
                (np.asarray(jf.sim3.exp(xi + h * e)) - np.asarray(jf.sim3.exp(xi - h * e)))
                / (2 * h)
                for e in np.eye(7)
            ],
            axis=-1,
        )
        np.testing.assert_allclose(J, numeric, atol=1e-8 * max(1, np.abs(J).max()))
        S = np.asarray(S)
        numeric = np.stack(
            [
                (np.asarray(jf.sim3.log(S + h * E)) - np.asarray(jf.sim3.log(S - h * E))) / (2 * h)
                for E in np.eye(16).reshape(16, 4, 4)
            ],
            axis=-1,
        ).reshape(7, 4, 4)
        np.testing.assert_allclose(G, numeric, atol=1e-7 * max(1, np.abs(G).max()))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_jacobian_gradients_are_finite_and_match_finite_differences(dtype):
    """The gradient of a weighted sum of `left_jacobian`'s entries (so also of `right_jacobian`,
    `Jl(-xi)`) at the same delicate points: finite in both dtypes, equal to central differences
    of the Jacobian in float64."""
    points = _GRADIENT_POINTS.astype(dtype)
    weights = np.random.default_rng(8).normal(size=(1, 7, 7)).astype(dtype)

    def losses(xi):  # one per point, each of its own point only
        return jnp.sum(weights * jf.sim3.left_jacobian(xi), axis=(-2, -1))

    gradient = np.asarray(jax.jit(jax.grad(lambda xi: jnp.sum(losses(xi))))(jnp.asarray(points)))
    assert gradient.dtype == dtype and np.isfinite(gradient).all()
    if dtype != np.float64:
        return
    h = 1e-6
    numeric = np.stack(
        [
            (np.asarray(losses(points + h * e)) - np.asarray(losses(points - h * e))) / (2 * h)
            for e in np.eye(7)
        ],
        axis=-1,
    )
    scale = np.maximum(1, np.abs(gradient).max(axis=-1, keepdims=True))
    np.testing.assert_allclose(gradient / scale, numeric / scale, atol=1e-7)


def test_parts_invert_retract_local_and_interpolate():
    rng = np.random.default_rng(5)
    R = np.asarray(jf.so3.exp(rng.normal(size=(4, 3))))
    s, t = np.array([0.5, 1.0, 2.0, 1e-3]), rng.normal(size=(4, 3))
    S = np.asarray(jf.sim3.from_scale_rotation_translation(s, R, t))
    np.testing.assert_allclose(S[:, :3, :3], s[:, None, None] * R, atol=1e-15)
    np.testing.assert_allclose(np.asarray(jf.sim3.scale(S)), s, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(jf.sim3.rotation(S)), R, atol=1e-15)
    np.testing.assert_allclose(np.asarray(jf.translation(S)), t, atol=1e-15)
    np.testing.assert_allclose(np.asarray(jf.sim3.invert(S)), np.linalg.inv(S), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jf.sim3.log(S))[:, 6], np.log(s), rtol=1e-14, atol=1e-15)
    delta = _random(rng, 4)
    moved = np.asarray(jf.sim3.retract(S, delta))
    np.testing.assert_allclose(moved, S @ np.asarray(jf.sim3.exp(delta)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jf.sim3.local(S, moved)), delta, atol=1e-10)
    np.testing.assert_allclose(np.asarray(jf.sim3.interpolate(S, moved, 0.0)), S, atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(jf.sim3.interpolate(S, moved, 1.0)), moved, rtol=1e-10, atol=1e-10
    )
    # The scale moves geometrically, and a pure scaling about the origin stays one.
    half = np.asarray(jf.sim3.interpolate(np.eye(4), np.diag([4.0, 4.0, 4.0, 1.0]), 0.5))
    np.testing.assert_allclose(half, np.diag([2.0, 2.0, 2.0, 1.0]), atol=1e-14)


def test_align_with_scale_returns_a_similarity():
    rng = np.random.default_rng(6)
    src = rng.normal(size=(50, 3))
    S_true = np.asarray(jf.sim3.exp(np.array([1.0, -2.0, 0.5, 0.3, 0.2, -0.4, np.log(3.0)])))
    dst = np.asarray(jf.apply(S_true, src))
    S, scale = jf.pose.align(src, dst, with_scale=True)
    np.testing.assert_allclose(np.asarray(S), S_true, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jf.sim3.scale(S)), np.asarray(scale), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(jf.sim3.log(S))[6], np.log(3.0), atol=1e-13)


def test_batches_vmap_jit_and_bad_input():
    rng = np.random.default_rng(7)
    xi = _random(rng, 6).reshape(2, 3, 7)
    S = jf.sim3.exp(xi)
    assert S.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(
        np.asarray(jax.vmap(jax.jit(jf.sim3.log))(S)), np.asarray(jf.sim3.log(S)), atol=1e-14
    )
    assert jf.sim3.left_jacobian(xi).shape == (2, 3, 7, 7)
    assert jf.sim3.adjoint(S).shape == (2, 3, 7, 7)
    np.testing.assert_allclose(np.asarray(jf.sim3.vee(jf.sim3.hat(xi))), xi, atol=1e-15)
    with pytest.raises(ValueError, match=r"xi must have shape \(\.\.\., 7\)"):
        jf.sim3.exp(np.zeros(6))
    with pytest.raises(ValueError, match=r"S must have shape \(\.\.\., 4, 4\)"):
        jf.sim3.log(np.eye(3))
    with pytest.raises(ValueError, match=r"delta must have shape \(\.\.\., 7\)"):
        jf.sim3.retract(np.eye(4), np.zeros(6))
    with pytest.raises(ValueError, match="R must have shape"):
        jf.sim3.from_scale_rotation_translation(1.0, np.eye(4), np.zeros(3))

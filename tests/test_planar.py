"""`so2` and `se2` against GTSAM's `Rot2` and `Pose2` (Expmap, Logmap, AdjointMap, compose,
inverse, transformFrom), at random and delicate angles, values and gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxframes as jf

gtsam = pytest.importorskip("gtsam")


def _tangents(rng, n):
    """n SE(2) tangents: random, tiny, exactly zero and near +-pi angles."""
    theta = np.concatenate(
        [
            rng.uniform(-np.pi, np.pi, n),
            10.0 ** rng.uniform(-12, -3, n) * rng.choice([-1, 1], n),
            np.zeros(3),
            (np.pi - 10.0 ** rng.uniform(-9, -3, n)) * rng.choice([-1, 1], n),
        ]
    )
    v = rng.normal(size=(len(theta), 2)) * np.array([[3.0, 1.0]])
    return np.column_stack([v, theta])


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-12), (np.float32, 2e-6)])
def test_exp_log_and_adjoint_equal_gtsam_and_expm(dtype, atol):
    """GTSAM's Expmap and Logmap divide by the angle (`(v' - R v') / w`): about eps / |w| off
    for tiny angles, so there the reference is `scipy.linalg.expm` of the hat matrix."""
    rng = np.random.default_rng(0)
    xi = _tangents(rng, 200)
    T = np.asarray(jf.se2.exp(xi.astype(dtype)))
    assert T.dtype == dtype
    tiny = np.abs(xi[:, 2]) < 1e-3
    expm = np.stack([scipy.linalg.expm(np.asarray(jf.se2.hat(x))) for x in xi])
    np.testing.assert_allclose(T[tiny], expm[tiny], atol=atol * 3)
    for k in np.flatnonzero(~tiny):
        pose = gtsam.Pose2.Expmap(xi[k])
        np.testing.assert_allclose(T[k], pose.matrix(), atol=atol * 3)
        np.testing.assert_allclose(
            np.asarray(jf.se2.adjoint(pose.matrix())), pose.AdjointMap(), atol=1e-14
        )
    logs = np.asarray(jf.se2.log(expm.astype(dtype)))
    # At +-pi either sign of the angle is right: compare the exponentials there.
    np.testing.assert_allclose(
        np.asarray(jf.se2.exp(logs.astype(np.float64))), expm, atol=atol * 10
    )
    inside = np.abs(xi[:, 2]) < np.pi - 1e-6
    np.testing.assert_allclose(logs[inside], xi[inside], atol=atol * 10, rtol=atol)
    for k in np.flatnonzero(~tiny & inside):
        reference = gtsam.Pose2.Logmap(gtsam.Pose2.Expmap(xi[k]))
        np.testing.assert_allclose(logs[k], reference, atol=atol * 10)
    R = np.asarray(jf.so2.exp(xi[:, 2:].astype(dtype)))
    for k in range(0, len(xi), 7):
        np.testing.assert_allclose(R[k], gtsam.Rot2(xi[k, 2]).matrix(), atol=atol)
    np.testing.assert_allclose(np.asarray(jf.so2.log(R))[inside], xi[inside, 2:], atol=atol * 10)


def test_group_operations_equal_gtsam():
    rng = np.random.default_rng(1)
    xi = _tangents(rng, 20)
    poses = [gtsam.Pose2.Expmap(x) for x in xi]
    A = np.stack([p.matrix() for p in poses])
    B = A[::-1].copy()
    for k in range(len(A)):
        a, b = poses[k], poses[len(A) - 1 - k]
        np.testing.assert_allclose(A[k] @ B[k], a.compose(b).matrix(), atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(jf.se2.invert(A[k])), a.inverse().matrix(), atol=1e-12
        )
        p = rng.normal(size=2)
        np.testing.assert_allclose(A[k][:2, :2] @ p + A[k][:2, 2], a.transformFrom(p), atol=1e-12)
        # local / retract: GTSAM's between and the right perturbation.
        delta = np.asarray(jf.se2.local(A[k], B[k]))
        np.testing.assert_allclose(np.asarray(jf.se2.exp(delta)), a.between(b).matrix(), atol=1e-10)
        np.testing.assert_allclose(np.asarray(jf.se2.retract(A[k], delta)), B[k], atol=1e-10)
    # Ad(T) xi = vee(T hat(xi) T^-1).
    x = rng.normal(size=(len(A), 3))
    lhs = np.einsum("nij,nj->ni", np.asarray(jf.se2.adjoint(A)), x)
    rhs = np.asarray(jf.se2.vee(A @ np.asarray(jf.se2.hat(x)) @ np.asarray(jf.se2.invert(A))))
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jf.se2.vee(jf.se2.hat(x))), x, atol=0)
    np.testing.assert_allclose(np.asarray(jf.so2.vee(jf.so2.hat(x[:, 2:]))), x[:, 2:], atol=0)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_gradients_are_finite_and_match_finite_differences(dtype):
    """At angle 0 exactly, tiny angles and generic ones: the Jacobian of exp and of log by
    autodiff against central differences (float64), finite in float32."""
    points = np.array([[0.3, -0.2, 0.0], [0.3, -0.2, 1e-9], [1.0, 2.0, 0.7], [-1.0, 0.5, -2.5]])
    for xi in points.astype(dtype):
        J = np.asarray(jax.jacfwd(jf.se2.exp)(jnp.asarray(xi)))
        G = np.asarray(jax.jacfwd(jf.se2.log)(jf.se2.exp(jnp.asarray(xi))))
        assert np.isfinite(J).all() and np.isfinite(G).all()
        if dtype == np.float64:
            h = 1e-6
            numeric = np.stack(
                [
                    (np.asarray(jf.se2.exp(xi + h * e)) - np.asarray(jf.se2.exp(xi - h * e)))
                    / (2 * h)
                    for e in np.eye(3)
                ],
                axis=-1,
            )
            np.testing.assert_allclose(J, numeric, atol=1e-8)
            T = np.asarray(jf.se2.exp(xi))
            numeric = np.stack(
                [
                    (np.asarray(jf.se2.log(T + h * E)) - np.asarray(jf.se2.log(T - h * E)))
                    / (2 * h)
                    for E in np.eye(9).reshape(9, 3, 3)
                ],
                axis=-1,
            ).reshape(3, 3, 3)
            np.testing.assert_allclose(G, numeric, atol=1e-7)


def test_interpolate_angles_and_bad_input():
    A, B = (
        np.asarray(jf.se2.exp(np.array([1.0, 0.0, 0.2]))),
        np.asarray(jf.se2.exp(np.array([0.0, 2.0, 1.4]))),
    )
    np.testing.assert_allclose(np.asarray(jf.se2.interpolate(A, B, 0.0)), A, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jf.se2.interpolate(A, B, 1.0)), B, atol=1e-12)
    R0, R1 = np.asarray(jf.so2.from_angle(0.2)), np.asarray(jf.so2.from_angle(1.4))
    np.testing.assert_allclose(
        np.asarray(jf.so2.to_angle(jf.so2.interpolate(R0, R1, 0.5))), 0.8, atol=1e-12
    )
    np.testing.assert_allclose(np.asarray(jf.so2.retract(R0, np.array([1.2]))), R1, atol=1e-12)
    with pytest.raises(ValueError, match=r"xi must have shape \(\.\.\., 3\)"):
        jf.se2.exp(np.zeros(6))
    with pytest.raises(ValueError, match=r"T must have shape \(\.\.\., 3, 3\)"):
        jf.se2.log(np.eye(4))


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-8), (np.float32, 2e-3)])
def test_jacobians_against_finite_differences_and_gtsam(dtype, atol):
    """`local(exp(xi), exp(xi + h d)) / h -> Jr d` (and the left one, and the inverses), at
    angle 0, tiny and generic angles; the right Jacobian equals GTSAM's ExpmapDerivative."""
    xs = np.array([[0.3, -0.2, 0.0], [0.3, -0.2, 1e-9], [1.0, 2.0, 0.7], [-1.0, 0.5, -2.5]])
    for xi in xs:
        Jr = np.asarray(jf.se2.right_jacobian(xi.astype(dtype)), np.float64)
        Jl = np.asarray(jf.se2.left_jacobian(xi.astype(dtype)), np.float64)
        h = 1e-6
        T = np.asarray(jf.se2.exp(xi))
        right = np.stack(
            [np.asarray(jf.se2.local(T, jf.se2.exp(xi + h * d))) / h for d in np.eye(3)], -1
        )
        left = np.stack(
            [
                np.asarray(
                    jf.se2.log(np.asarray(jf.se2.exp(xi + h * d)) @ np.asarray(jf.se2.invert(T)))
                )
                / h
                for d in np.eye(3)
            ],
            -1,
        )
        np.testing.assert_allclose(Jr, right, atol=atol + 1e-5)
        np.testing.assert_allclose(Jl, left, atol=atol + 1e-5)
        np.testing.assert_allclose(
            np.asarray(jf.se2.left_jacobian(-xi)), np.asarray(jf.se2.right_jacobian(xi)), atol=1e-15
        )
        for J, inverse in ((Jr, jf.se2.right_jacobian_inverse), (Jl, jf.se2.left_jacobian_inverse)):
            np.testing.assert_allclose(
                np.asarray(inverse(xi.astype(dtype))) @ J, np.eye(3), atol=atol
            )
        if abs(xi[2]) > 1e-3:
            np.testing.assert_allclose(Jr, gtsam.Pose2.ExpmapDerivative(xi), atol=atol)

"""`jaxframes.uncertain` and the covariance converters of `jaxframes.convert`.

References, none of them jaxframes' own formulas:
  * pycolmap's Rigid3d covariance helpers (`get_covariance_for_inverse`,
    `get_covariance_for_composed_rigid3d`, `get_covariance_for_relative_rigid3d`), whose
    convention is measured here by sampling (left perturbation, `(omega, v)` order);
  * GTSAM's Pose3 Jacobians (`compose`, `inverse`, `between`) and its marginals of a factor
    graph (right perturbation, `(omega, v)` order);
  * pytransform3d's fourth-order compounding and pose fusion (Barfoot and Furgale 2014);
  * Monte Carlo draws with NumPy's generator, and NumPy / SciPy for the Mahalanobis distance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pycolmap
import pytest
import scipy.linalg
from _samples import assert_finite, finite_difference_jacobian, rigid_frames

import jaxframes as jf

U, C = jf.uncertain, jf.convert

# (v, omega) <-> (omega, v): the permutation P, its own inverse.
SWAP = [3, 4, 5, 0, 1, 2]

POSE_KINDS = ("uniform", "tiny", "near_pi", "delicate")  # "delicate": 0, 1e-8, ..., pi


def _spd(rng, n, scale=1.0, dim=6, floor=1e-2):
    """(n, dim, dim) random symmetric positive definite matrices, eigenvalues from
    `scale * floor` to about `4 scale` (condition up to ~1e3 by default)."""
    A = rng.normal(size=(n, dim, dim))
    return scale * (A @ np.swapaxes(A, -1, -2) / dim + floor * np.eye(dim))


def _relative_error(actual, expected):
    """Per case: max |actual - expected| / max |expected| over the last two axes."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    return np.abs(actual - expected).max(axis=(-2, -1)) / np.abs(expected).max(axis=(-2, -1))


def _rigid3d(T):
    return pycolmap.Rigid3d(np.asarray(T, dtype=np.float64)[:3])


def _inv(T):
    return np.linalg.inv(np.asarray(T))


def _colmap_map(T):
    """The linear map of `to_colmap_rigid3d_covariance`, written from its definition:
    `P Ad(T)`, Ad in (v, omega) order (`[[R, hat(t) R], [0, R]]`, NumPy)."""
    R, t = T[:3, :3], T[:3, 3]
    hat_t = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ad = np.block([[R, hat_t @ R], [np.zeros((3, 3)), R]])
    return Ad[SWAP]


def _z_scores(e, Sigma):
    """(21,) |empirical second moment of draws e (M, 6) - Sigma| / its standard error, over
    the upper triangle. Each empirical entry is a mean of M iid products, so for M = 2e5 its
    z-score is standard normal to good accuracy when the model is right; the union bound makes
    max z > 5 over 21 entries a 1e-5 event."""
    products = e[:, :, None] * e[:, None, :]
    error = np.abs(products.mean(axis=0) - Sigma) / (products.std(axis=0) / np.sqrt(len(e)))
    return error[np.triu_indices(6)]


# ---------------------------------------------------------------------------------------------
# COLMAP's convention, measured by sampling, and agreement with pycolmap


def _draws(rng, Sigma, M):
    return rng.normal(size=(M, Sigma.shape[-1])) @ np.linalg.cholesky(Sigma).T


def _perturb(T, xi, side):
    """`exp(xi) T` ("left") or `T exp(xi)` ("right") with COLMAP-ordered twists (omega, v)."""
    E = np.asarray(jf.se3.exp(xi[..., SWAP]))
    return E @ T if side == "left" else T @ E


def _chart(T_mean, T, side):
    """The (omega, v) twist of `T` about `T_mean` in the perturbation of `side`."""
    D = T @ _inv(T_mean) if side == "left" else _inv(T_mean) @ T
    return np.asarray(jf.se3.log(D))[..., SWAP]


@pytest.mark.parametrize("operation", ["inverse", "composed", "relative"])
def test_colmap_convention_by_sampling(operation):
    """pycolmap's helpers propagate a LEFT perturbation `exp(xi) T`, xi = (omega, v): draws of
    that model, combined and charted back, have pycolmap's covariance within sampling error
    (max z < 5), and the right-perturbation reading is rejected (z in the tens)."""
    rng = np.random.default_rng(0)
    T_a, T_b = rigid_frames(rng, 2, scale=3.0)
    M = 200_000
    if operation == "inverse":
        S = _spd(rng, 1, 1e-4)[0]
        predicted = pycolmap.get_covariance_for_inverse(_rigid3d(T_a), S)
    else:
        S = _spd(rng, 1, 1e-4, dim=12)[0]
        if operation == "composed":
            predicted = pycolmap.get_covariance_for_composed_rigid3d(_rigid3d(T_a), S)
        else:  # b_from_a = b_from_c a_from_c^-1 of (a_from_c, b_from_c)
            predicted = pycolmap.get_covariance_for_relative_rigid3d(
                _rigid3d(T_a), _rigid3d(T_b), S
            )
    xi = _draws(rng, S, M)
    z = {}
    for side in ("left", "right"):
        A = _perturb(T_a, xi[:, :6], side)
        if operation == "inverse":
            e = _chart(_inv(T_a), _inv(A), side)
        elif operation == "composed":
            e = _chart(T_a @ T_b, A @ _perturb(T_b, xi[:, 6:], side), side)
        else:
            e = _chart(T_b @ _inv(T_a), _perturb(T_b, xi[:, 6:], side) @ _inv(A), side)
        z[side] = _z_scores(e, predicted).max()
    assert z["left"] < 5, z
    assert z["right"] > 20, z


def _colmap_joint(T_a, Sigma_a, T_b, Sigma_b, Sigma_ab=None):
    """COLMAP's 12x12 joint covariance of two poses from jaxframes' blocks (the converter on
    the diagonal blocks, its linear map on the cross block)."""
    J = np.zeros((12, 12))
    J[:6, :6] = C.to_colmap_rigid3d_covariance(T_a, Sigma_a)
    J[6:, 6:] = C.to_colmap_rigid3d_covariance(T_b, Sigma_b)
    if Sigma_ab is not None:
        J[:6, 6:] = _colmap_map(T_a) @ Sigma_ab @ _colmap_map(T_b).T
        J[6:, :6] = J[:6, 6:].T
    return J


def _pairs(kind, n=40, seed=1, correlated=False):
    rng = np.random.default_rng(seed)
    T_a = rigid_frames(rng, n, kind, scale=3.0)
    T_b = rigid_frames(rng, n, kind, scale=3.0)
    joint = _spd(rng, n, 0.1, dim=12)
    S_a, S_b = joint[:, :6, :6], joint[:, 6:, 6:]
    S_ab = joint[:, :6, 6:] if correlated else None
    if not correlated:
        S_a, S_b = _spd(rng, n, 0.1), _spd(rng, n, 0.1)
    return T_a, S_a, T_b, S_b, S_ab


@pytest.mark.parametrize("correlated", [False, True])
@pytest.mark.parametrize("kind", POSE_KINDS)
def test_compose_matches_colmap(kind, correlated):
    T_a, S_a, T_b, S_b, S_ab = _pairs(kind, correlated=correlated)
    T, S = U.compose(T_a, S_a, T_b, S_b, Sigma_ab=S_ab)
    np.testing.assert_allclose(np.asarray(T), T_a @ T_b, atol=1e-12)
    theirs = np.stack(
        [
            pycolmap.get_covariance_for_composed_rigid3d(
                _rigid3d(T_a[i]),
                _colmap_joint(T_a[i], S_a[i], T_b[i], S_b[i], None if S_ab is None else S_ab[i]),
            )
            for i in range(len(T_a))
        ]
    )
    assert _relative_error(C.from_colmap_rigid3d_covariance(T, theirs), S).max() < 1e-9
    assert _relative_error(C.to_colmap_rigid3d_covariance(T, S), theirs).max() < 1e-9


@pytest.mark.parametrize("kind", POSE_KINDS)
def test_invert_matches_colmap(kind):
    T_a, S_a, *_ = _pairs(kind)
    T_inv, S_inv = U.invert(T_a, S_a)
    np.testing.assert_allclose(np.asarray(T_inv), _inv(T_a), atol=1e-12)
    theirs = np.stack(
        [
            pycolmap.get_covariance_for_inverse(
                _rigid3d(T), np.asarray(C.to_colmap_rigid3d_covariance(T, S))
            )
            for T, S in zip(T_a, S_a, strict=True)
        ]
    )
    assert _relative_error(C.from_colmap_rigid3d_covariance(T_inv, theirs), S_inv).max() < 1e-9


@pytest.mark.parametrize("correlated", [False, True])
@pytest.mark.parametrize("kind", POSE_KINDS)
def test_relative_matches_colmap(kind, correlated):
    """Ours: `T_a_b = T_w_a^-1 T_w_b`. COLMAP's relative(base, target) is `target base^-1`,
    so it gets `a_from_w = T_w_a^-1` as target and `b_from_w = T_w_b^-1` as base, their
    covariances from pycolmap's own inverse (and the cross block through the inverses' linear
    maps, `-Ad(T)` in COLMAP's left convention; the sign is the same on both sides)."""
    T_a, S_a, T_b, S_b, S_ab = _pairs(kind, seed=2, correlated=correlated)
    T, S = U.relative(T_a, S_a, T_b, S_b, Sigma_ab=S_ab)
    np.testing.assert_allclose(np.asarray(T), _inv(T_a) @ T_b, atol=1e-11)
    theirs = []
    for i in range(len(T_a)):
        joint = _colmap_joint(T_a[i], S_a[i], T_b[i], S_b[i], None if S_ab is None else S_ab[i])
        # Inverse of each pose (COLMAP's left convention: eps -> -Ad(T^-1) eps, the same
        # linear map as in GetCovarianceForRigid3dInverse); order (b_from_w, a_from_w).
        Ad_inv = [_rigid3d(X).adjoint_inverse() for X in (T_a[i], T_b[i])]
        G = np.zeros((12, 12))
        G[:6, 6:], G[6:, :6] = Ad_inv[1], Ad_inv[0]
        joint_inv = G @ joint @ G.T
        inverse = pycolmap.get_covariance_for_inverse(_rigid3d(T_a[i]), joint[:6, :6])
        assert _relative_error(joint_inv[6:, 6:], inverse) < 1e-12
        theirs.append(
            pycolmap.get_covariance_for_relative_rigid3d(
                _rigid3d(_inv(T_b[i])), _rigid3d(_inv(T_a[i])), joint_inv
            )
        )
    assert _relative_error(C.from_colmap_rigid3d_covariance(T, np.stack(theirs)), S).max() < 1e-9


def test_colmap_converter_is_its_definition_and_round_trips():
    rng = np.random.default_rng(3)
    T = rigid_frames(rng, 5, scale=3.0)
    S = _spd(rng, 5)
    ours = np.asarray(C.to_colmap_rigid3d_covariance(T, S))
    expected = np.stack([_colmap_map(X) @ s @ _colmap_map(X).T for X, s in zip(T, S, strict=True)])
    np.testing.assert_allclose(ours, expected, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(C.from_colmap_rigid3d_covariance(T, ours), S, atol=1e-12)
    np.testing.assert_allclose(ours, np.swapaxes(ours, -1, -2), atol=0)  # symmetric


# ---------------------------------------------------------------------------------------------
# GTSAM: Pose3 Jacobians and factor-graph marginals


def test_gtsam_jacobians():
    """GTSAM's Jacobians of compose, inverse and between (its right perturbation, (omega, v)
    order) propagate the covariances as ours do, after the permutation."""
    gtsam = pytest.importorskip("gtsam")
    T_a, S_a, T_b, S_b, _ = _pairs("uniform", n=10, seed=4)
    to_g, from_g = C.to_gtsam_pose3_covariance, C.from_gtsam_pose3_covariance
    for i in range(len(T_a)):
        a, b = gtsam.Pose3(T_a[i]), gtsam.Pose3(T_b[i])
        G_a, G_b = np.asarray(to_g(S_a[i])), np.asarray(to_g(S_b[i]))
        H1, H2 = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
        a.compose(b, H1, H2)
        ref = H1 @ G_a @ H1.T + H2 @ G_b @ H2.T
        assert _relative_error(from_g(ref), U.compose(T_a[i], S_a[i], T_b[i], S_b[i])[1]) < 1e-12
        a.between(b, H1, H2)
        ref = H1 @ G_a @ H1.T + H2 @ G_b @ H2.T
        assert _relative_error(from_g(ref), U.relative(T_a[i], S_a[i], T_b[i], S_b[i])[1]) < 1e-12
        a.inverse(H1)
        ref = H1 @ G_a @ H1.T
        assert _relative_error(from_g(ref), U.invert(T_a[i], S_a[i])[1]) < 1e-12


def test_gtsam_marginals():
    """A prior on x0 and a between factor x0 -> x1 at their optimum: GTSAM's marginal of x1 is
    `compose(x0, Sigma_0, Z, Sigma_Z)`, and the relative pose of the joint marginal, cross
    covariance included, has the between factor's covariance exactly."""
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(5)
    T_0, Z = rigid_frames(rng, 2, scale=3.0)
    S_0, S_Z = _spd(rng, 2, 0.1)
    to_g, from_g = C.to_gtsam_pose3_covariance, C.from_gtsam_pose3_covariance
    graph = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Gaussian.Covariance
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(T_0), noise(np.asarray(to_g(S_0)))))
    graph.add(gtsam.BetweenFactorPose3(0, 1, gtsam.Pose3(Z), noise(np.asarray(to_g(S_Z)))))
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3(T_0))
    values.insert(1, gtsam.Pose3(T_0 @ Z))
    marginals = gtsam.Marginals(graph, values)
    T_1, S_1 = U.compose(T_0, S_0, Z, S_Z)
    assert _relative_error(from_g(marginals.marginalCovariance(1)), S_1) < 1e-9
    joint = marginals.jointMarginalCovariance(gtsam.KeyVector([0, 1])).fullMatrix()
    blocks = [
        [np.asarray(from_g(joint[6 * i : 6 * i + 6, 6 * j : 6 * j + 6])) for j in (0, 1)]
        for i in (0, 1)
    ]
    _, S_rel = U.relative(T_0, blocks[0][0], T_1, blocks[1][1], Sigma_ab=blocks[0][1])
    assert _relative_error(S_rel, S_Z) < 1e-8


def test_gtsam_converter_round_trip():
    S = _spd(np.random.default_rng(6), 3)
    G = np.asarray(C.to_gtsam_pose3_covariance(S))
    np.testing.assert_array_equal(G, S[:, SWAP][:, :, SWAP])
    np.testing.assert_array_equal(C.from_gtsam_pose3_covariance(G), S)


# ---------------------------------------------------------------------------------------------
# Monte Carlo: first order within sampling error for small uncertainties, fourth order for
# large ones


def _composed_draws(rng, T_a, S_a, T_b, S_b, M):
    """Twists `se3.local(T_a T_b, T_a exp(eps_a) T_b exp(eps_b))` of M NumPy draws."""
    e_a, e_b = _draws(rng, S_a, M), _draws(rng, S_b, M)
    T = jf.compose(jf.compose(T_a, jf.se3.exp(e_a)), jf.compose(T_b, jf.se3.exp(e_b)))
    return np.asarray(jf.se3.local(T_a @ T_b, T))


def test_compose_first_order_within_sampling_error():
    """Standard deviations 0.01 (m, rad): the neglected terms are O(sigma^2) ~ 1e-4 relative,
    far below the 0.3 % sampling error of 2e5 draws, so every entry has max z < 5."""
    rng = np.random.default_rng(7)
    T_a, T_b = rigid_frames(rng, 2, scale=2.0)
    S_a, S_b = _spd(rng, 2, 1e-4)
    e = _composed_draws(rng, T_a, S_a, T_b, S_b, 200_000)
    _, S = U.compose(T_a, S_a, T_b, S_b)
    assert _z_scores(e, np.asarray(S)).max() < 5


def test_compose_fourth_order_beats_first_order():
    """Barfoot and Furgale's qualitative result (their sec. III, compounding): rotation
    standard deviation 0.3 rad, translation 0.1 m. Against 2e5 draws the fourth order is
    within sampling error (measured: max z 2.4, relative Frobenius error 0.4 %, the sampling
    floor) while first order is rejected (max z 13, error 0.9 %)."""
    rng = np.random.default_rng(0)
    T_a, T_b = np.asarray(jf.se3.sample_uniform(jax.random.key(1), (2,), scale=1.0))
    S = np.diag([0.1**2] * 3 + [0.3**2] * 3)
    e = _composed_draws(rng, T_a, S, T_b, S, 200_000)
    monte_carlo = e.T @ e / len(e)
    S_1 = np.asarray(U.compose(T_a, S, T_b, S, order=1)[1])
    S_4 = np.asarray(U.compose(T_a, S, T_b, S, order=4)[1])
    z_1, z_4 = _z_scores(e, S_1).max(), _z_scores(e, S_4).max()
    assert z_4 < 5 < z_1, (z_1, z_4)
    error_1 = np.linalg.norm(S_1 - monte_carlo) / np.linalg.norm(monte_carlo)
    error_4 = np.linalg.norm(S_4 - monte_carlo) / np.linalg.norm(monte_carlo)
    assert error_4 < 0.6 * error_1, (error_1, error_4)


@pytest.mark.parametrize("scale", [1e-2, 0.3])
def test_fourth_order_matches_pytransform3d(scale):
    """pytransform3d's `concat_globally_uncertain_transforms` (Barfoot and Furgale's fourth
    order in their left convention, `(omega, v)` order like COLMAP's helpers): ours, applied
    in the right convention, agrees after conversion to rounding. `T_b2c @ T_a2b` there."""
    uncertainty = pytest.importorskip("pytransform3d.uncertainty")
    T_a, S_a, T_b, S_b, _ = _pairs("uniform", n=6, seed=9)
    S_a, S_b = scale * S_a, scale * S_b
    T, S = U.compose(T_a, S_a, T_b, S_b, order=4)
    left = C.to_colmap_rigid3d_covariance
    for i in range(len(T_a)):
        mean, cov = uncertainty.concat_globally_uncertain_transforms(
            T_b[i], np.asarray(left(T_b[i], S_b[i])), T_a[i], np.asarray(left(T_a[i], S_a[i]))
        )
        np.testing.assert_allclose(mean, T[i], atol=1e-12)
        assert _relative_error(C.from_colmap_rigid3d_covariance(mean, cov), S[i]) < 1e-12


def test_relative_fourth_order_is_composition_of_exact_inverse():
    T_a, S_a, T_b, S_b, _ = _pairs("uniform", n=4, seed=10)
    T_inv, S_inv = U.invert(T_a, S_a)
    expected = U.compose(T_inv, S_inv, T_b, S_b, order=4)
    for ours, theirs in zip(U.relative(T_a, S_a, T_b, S_b, order=4), expected, strict=True):
        np.testing.assert_allclose(ours, theirs, atol=1e-12)


def test_invert_is_exact_by_sampling():
    """The inverse's covariance is exact: with a large uncertainty (0.5 rad) the draws still
    match within sampling error."""
    rng = np.random.default_rng(11)
    (T,) = rigid_frames(rng, 1, scale=2.0)
    S = np.diag([0.2**2] * 3 + [0.5**2] * 3)
    e = _draws(rng, S, 200_000)
    T_inv, S_inv = U.invert(T, S)
    draws = jf.invert_rigid(jf.compose(T, jf.se3.exp(e)))
    assert _z_scores(np.asarray(jf.se3.local(T_inv, draws)), np.asarray(S_inv)).max() < 5


# ---------------------------------------------------------------------------------------------
# fuse


def test_fuse_equal_means_is_the_information_sum():
    rng = np.random.default_rng(12)
    (T,) = rigid_frames(rng, 1, "near_pi", scale=3.0)
    S = _spd(rng, 3, 0.1)
    T_f, S_f = U.fuse(np.stack([T] * 3), S)
    np.testing.assert_allclose(T_f, T, atol=1e-12)
    expected = np.linalg.inv(np.sum(np.linalg.inv(S), axis=0))
    assert _relative_error(S_f, expected) < 1e-11


def _fusion_cost(T_i, information):
    """`d -> 1/2 sum_i |log(T_i^-1 T exp(d))|^2_{Omega_i}`, the objective, written directly."""

    def cost(T, d):
        r = jf.se3.local(T_i, jf.se3.retract(T, d)[None])
        return 0.5 * jnp.sum(r * jnp.einsum("nij,nj->ni", information, r))

    return cost


@pytest.mark.parametrize("kind", ["uniform", "near_pi"])
def test_fuse_is_a_stationary_point(kind):
    """Estimates 0.1 apart (m, rad): the gradient of the objective in the right perturbation,
    the information-weighted sum of the residuals' transposed Jacobians, vanishes at the
    result (1e-10 of the size of its terms)."""
    rng = np.random.default_rng(13)
    (T,) = rigid_frames(rng, 1, kind, scale=3.0)
    T_i = np.asarray(jf.se3.retract(T, 0.1 * rng.normal(size=(5, 6))))
    S_i = _spd(rng, 5, 0.01)
    T_f, _ = U.fuse(T_i, S_i)
    information = np.linalg.inv(S_i)
    gradient = jax.jit(jax.grad(_fusion_cost(T_i, information), argnums=1))(T_f, jnp.zeros(6))
    r = np.asarray(jf.se3.local(T_i, np.asarray(T_f)[None]))
    scale = np.abs(np.einsum("nij,nj->ni", information, r)).sum()
    assert np.abs(gradient).max() < 1e-10 * scale, (gradient, scale)


def test_fuse_matches_pytransform3d():
    uncertainty = pytest.importorskip("pytransform3d.uncertainty")
    rng = np.random.default_rng(14)
    (T,) = rigid_frames(rng, 1, scale=2.0)
    T_i = np.asarray(jf.se3.retract(T, 0.1 * rng.normal(size=(4, 6))))
    S_i = _spd(rng, 4, 0.01)
    T_f, S_f = U.fuse(T_i, S_i)
    mean, cov, _ = uncertainty.pose_fusion(
        T_i, np.asarray(C.to_colmap_rigid3d_covariance(T_i, S_i))
    )
    np.testing.assert_allclose(T_f, mean, atol=1e-12)
    assert _relative_error(C.from_colmap_rigid3d_covariance(mean, cov), S_f) < 1e-10


def test_fuse_batches_and_broadcasts():
    rng = np.random.default_rng(15)
    T = rigid_frames(rng, 6, scale=2.0).reshape(2, 3, 4, 4)
    T_i = np.asarray(jf.se3.retract(T[:, :, None], 0.05 * rng.normal(size=(2, 3, 4, 6))))
    S_i = _spd(rng, 4, 0.01)  # (4, 6, 6): the same N covariances for every batch entry
    T_f, S_f = U.fuse(T_i, S_i)
    assert T_f.shape == (2, 3, 4, 4) and S_f.shape == (2, 3, 6, 6)
    T_1, S_1 = U.fuse(T_i[1, 2], S_i)
    np.testing.assert_allclose(T_f[1, 2], T_1, atol=1e-12)
    np.testing.assert_allclose(S_f[1, 2], S_1, rtol=1e-10)


# ---------------------------------------------------------------------------------------------
# mahalanobis and sample


def _vee_np(X):
    return np.array([X[0, 3], X[1, 3], X[2, 3], X[2, 1], X[0, 2], X[1, 0]])


@pytest.mark.parametrize("kind", ["uniform", "tiny", "near_pi"])
def test_mahalanobis_against_numpy(kind):
    """eps = vee(logm(T^-1 T_other)) (SciPy's matrix logarithm), d^2 = eps^T Sigma^-1 eps."""
    rng = np.random.default_rng(16)
    T = rigid_frames(rng, 8, kind, scale=3.0)
    T_other = T @ rigid_frames(rng, 8, "uniform", scale=1.0)
    S = _spd(rng, 8)
    d = np.asarray(U.mahalanobis(T, S, T_other))
    d2 = np.asarray(U.mahalanobis(T, S, T_other, squared=True))
    for i in range(8):
        eps = _vee_np(np.real(scipy.linalg.logm(_inv(T[i]) @ T_other[i])))
        expected = eps @ np.linalg.solve(S[i], eps)
        np.testing.assert_allclose(d2[i], expected, rtol=1e-9)
        np.testing.assert_allclose(d[i], np.sqrt(expected), rtol=1e-9)


def test_sample_statistics_and_chi_square():
    """`se3.local(T, draws)` has mean 0 (|mean| within 5 standard errors) and covariance Sigma
    (max z < 5); the squared Mahalanobis distances of the draws average 6 (chi-square with 6
    degrees of freedom: variance 12, so the mean of 2e5 has standard error 0.008)."""
    rng = np.random.default_rng(17)
    (T,) = rigid_frames(rng, 1, "near_pi", scale=3.0)
    (S,) = _spd(rng, 1, 0.05)
    draws = U.sample(jax.random.key(0), T, S, shape=(200_000,))
    assert draws.shape == (200_000, 4, 4)
    e = np.asarray(jf.se3.local(T, draws))
    standard_error = np.sqrt(np.diag(S) / len(e))
    assert np.all(np.abs(e.mean(axis=0)) < 5 * standard_error)
    assert _z_scores(e, S).max() < 5
    d2 = np.asarray(U.mahalanobis(T, S, draws, squared=True))
    assert abs(d2.mean() - 6) < 5 * np.sqrt(12 / len(d2))


def test_sample_keys_and_shapes():
    rng = np.random.default_rng(18)
    T = rigid_frames(rng, 3, scale=2.0).reshape(3, 1, 4, 4)
    S = _spd(rng, 2, 0.01).reshape(1, 2, 6, 6)
    key = jax.random.key(5)
    a = U.sample(key, T, S, shape=(4, 2))
    assert a.shape == (4, 2, 3, 2, 4, 4)
    np.testing.assert_array_equal(a, U.sample(key, T, S, shape=(4, 2)))
    np.testing.assert_array_equal(a, jax.jit(U.sample, static_argnames="shape")(key, T, S, (4, 2)))
    assert not np.allclose(a, U.sample(jax.random.key(6), T, S, shape=(4, 2)))
    assert U.sample(key, T[0, 0], S[0, 0]).shape == (4, 4)
    assert U.sample(key, T[0, 0], S[0, 0], shape=7).shape == (7, 4, 4)
    assert U.sample(jax.random.PRNGKey(0), T[0, 0], S[0, 0]).shape == (4, 4)  # a raw key
    assert jf.is_rigid(a).all()


# ---------------------------------------------------------------------------------------------
# jit, vmap, broadcasting, gradients, dtypes, errors


def _arguments(rng, n=None):
    shape = () if n is None else (n,)
    T_a, T_b, T_c = (
        rigid_frames(rng, 1 if n is None else n, scale=2.0).reshape(shape + (4, 4))
        for _ in range(3)
    )
    # Well conditioned (eigenvalues 0.015 to 0.2), so that central differences in the
    # covariances' entries stay accurate.
    S_a, S_b = (
        _spd(rng, 1 if n is None else n, 0.05, floor=0.3).reshape(shape + (6, 6)) for _ in range(2)
    )
    return T_a, S_a, T_b, S_b, T_c


CALLS = {
    "compose": lambda T_a, S_a, T_b, S_b, T_c: U.compose(T_a, S_a, T_b, S_b),
    "compose4": lambda T_a, S_a, T_b, S_b, T_c: U.compose(T_a, S_a, T_b, S_b, order=4),
    "compose_cross": lambda T_a, S_a, T_b, S_b, T_c: U.compose(
        T_a, S_a, T_b, S_b, Sigma_ab=0.1 * S_a
    ),
    "invert": lambda T_a, S_a, T_b, S_b, T_c: U.invert(T_a, S_a),
    "relative": lambda T_a, S_a, T_b, S_b, T_c: U.relative(T_a, S_a, T_b, S_b),
    "relative4": lambda T_a, S_a, T_b, S_b, T_c: U.relative(T_a, S_a, T_b, S_b, order=4),
    "fuse": lambda T_a, S_a, T_b, S_b, T_c: U.fuse(
        jnp.stack([T_a, T_b], -3), jnp.stack([S_a, S_b], -3)
    ),
    "mahalanobis": lambda T_a, S_a, T_b, S_b, T_c: U.mahalanobis(T_a, S_a, T_c),
    "sample": lambda T_a, S_a, T_b, S_b, T_c: U.sample(jax.random.key(0), T_a, S_a),
    "to_colmap": lambda T_a, S_a, T_b, S_b, T_c: C.to_colmap_rigid3d_covariance(T_a, S_a),
    "from_colmap": lambda T_a, S_a, T_b, S_b, T_c: C.from_colmap_rigid3d_covariance(T_a, S_a),
    "to_gtsam": lambda T_a, S_a, T_b, S_b, T_c: C.to_gtsam_pose3_covariance(S_a),
}


@pytest.mark.parametrize("name", CALLS)
def test_jit_and_vmap(name):
    """A batch of 3 in one call (the public functions' own compiled call), under the user's
    `jit`, and `jit(vmap)` over single cases: the same values."""
    call = CALLS[name]
    args = [jnp.asarray(a) for a in _arguments(np.random.default_rng(19), 3)]
    batched = call(*args)
    mapped = jax.jit(jax.vmap(call))(*args)
    if name == "sample":  # one key for the batch: compare draws of each entry separately
        for i in range(3):
            np.testing.assert_allclose(mapped[i], call(*(a[i] for a in args)), atol=1e-12)
        return
    jitted = jax.jit(call)(*args)
    for x, y, z in zip(
        jax.tree_util.tree_leaves(batched),
        jax.tree_util.tree_leaves(jitted),
        jax.tree_util.tree_leaves(mapped),
        strict=True,
    ):
        np.testing.assert_allclose(y, x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(z, x, rtol=1e-10, atol=1e-12)


def test_broadcasting():
    """Batch shapes (3, 1, 2) and (1, 5, 1) broadcast to (3, 5, 2), equal to one-by-one calls."""
    rng = np.random.default_rng(20)
    T_a = rigid_frames(rng, 6, scale=2.0).reshape(3, 1, 2, 4, 4)
    S_a = _spd(rng, 6, 0.05).reshape(3, 1, 2, 6, 6)
    T_b = rigid_frames(rng, 5, scale=2.0).reshape(1, 5, 1, 4, 4)
    S_b = _spd(rng, 5, 0.05).reshape(1, 5, 1, 6, 6)
    for order in (1, 4):
        T, S = U.compose(T_a, S_a, T_b, S_b, order=order)
        assert T.shape == (3, 5, 2, 4, 4) and S.shape == (3, 5, 2, 6, 6)
        T1, S1 = U.compose(T_a[2, 0, 1], S_a[2, 0, 1], T_b[0, 4, 0], S_b[0, 4, 0], order=order)
        np.testing.assert_allclose(T[2, 4, 1], T1, atol=1e-12)
        np.testing.assert_allclose(S[2, 4, 1], S1, atol=1e-12)
    # Sigma of a composition does not depend on T_a: it is broadcast to T_a's batch anyway.
    T, S = U.compose(T_a, S_a[0, 0, 0], T_b[0, 0, 0], S_b[0, 0, 0])
    assert S.shape == (3, 1, 2, 6, 6)
    assert U.mahalanobis(T_a, S_b, T_b).shape == (3, 5, 2)
    assert U.invert(T_a, S_b)[1].shape == (3, 5, 2, 6, 6)


def _twist_input(f, T_a, S_a, T_b, S_b):
    """`f` as a function of one flat vector: twists moving T_a and T_b (right), and additive
    changes of the covariances' lower triangles (mirrored, so they stay symmetric)."""
    rows, cols = np.tril_indices(6)

    def sym(x):
        L = jnp.zeros((6, 6), x.dtype).at[rows, cols].set(x)
        return L + L.T - jnp.diag(jnp.diag(L))

    def g(x):
        A = jf.se3.retract(T_a, x[:6])
        B = jf.se3.retract(T_b, x[6:12])
        return f(A, S_a + sym(x[12:33]), B, S_b + sym(x[33:54]))

    return g


GRADIENT_CASES = {
    "compose": lambda A, S, B, R: U.compose(A, S, B, R),
    "compose4": lambda A, S, B, R: U.compose(A, S, B, R, order=4),
    "relative4": lambda A, S, B, R: U.relative(A, S, B, R, order=4),
    "invert": lambda A, S, B, R: U.invert(A, S),
    "fuse": lambda A, S, B, R: U.fuse(jnp.stack([A, B]), jnp.stack([S, R]), iterations=5),
    "mahalanobis": lambda A, S, B, R: U.mahalanobis(A, S, B),
    "sample": lambda A, S, B, R: U.sample(jax.random.key(3), A, S, shape=(2,)),
    "to_colmap": lambda A, S, B, R: C.to_colmap_rigid3d_covariance(A, S),
    "from_colmap": lambda A, S, B, R: C.from_colmap_rigid3d_covariance(A, S),
}


@pytest.mark.parametrize("name", GRADIENT_CASES)
def test_gradients_match_finite_differences(name):
    """Reverse mode of `<W, f>` in float64 against central differences (h = 1e-6: error about
    eps |f| / h + h^2 |f'''| ~ 1e-9 for |f| ~ 1; compared at 1e-6 of the gradient's size)."""
    rng = np.random.default_rng(21)
    T_a, S_a, T_b, S_b, _ = _arguments(rng)
    T_b = np.asarray(jf.se3.retract(T_a, 0.1 * rng.normal(size=6)))  # close, for fuse
    g = _twist_input(GRADIENT_CASES[name], T_a, S_a, T_b, S_b)
    x = np.zeros(54)
    shapes = jax.eval_shape(g, x)
    weights = [rng.normal(size=s.shape) for s in jax.tree_util.tree_leaves(shapes)]

    def projection(x):
        leaves = jax.tree_util.tree_leaves(g(x))
        return sum(jnp.sum(w * leaf) for w, leaf in zip(weights, leaves, strict=True))

    gradient = np.asarray(jax.jit(jax.grad(projection))(jnp.asarray(x)))
    assert_finite(gradient, name)
    fd = finite_difference_jacobian(jax.jit(projection), x)  # compiled once, not op by op
    scale = max(1.0, np.abs(fd).max())
    np.testing.assert_allclose(gradient, fd, atol=1e-6 * scale, err_msg=name)


def test_fuse_forward_mode_matches_finite_differences():
    """`fuse`'s implicit derivative in forward mode (`jax.jvp`) along a random direction of
    the twists and covariances, against a central difference, float64; the estimates 0.3
    apart, so that the Hessian's second-order terms (left out by Gauss-Newton's) matter."""
    rng = np.random.default_rng(23)
    T_a, S_a, _, S_b, _ = _arguments(rng)
    T_b = np.asarray(jf.se3.retract(T_a, 0.3 * rng.normal(size=6)))
    g = _twist_input(
        lambda A, S, B, R: U.fuse(jnp.stack([A, B]), jnp.stack([S, R]), iterations=20),
        T_a,
        S_a,
        T_b,
        S_b,
    )
    x, v, h = jnp.zeros(54), jnp.asarray(rng.normal(size=54)), 1e-6
    _, tangent = jax.jit(lambda x, v: jax.jvp(g, (x,), (v,)))(x, v)
    f = jax.jit(g)
    for d, plus, minus in zip(tangent, f(x + h * v), f(x - h * v), strict=True):
        fd = (np.asarray(plus) - np.asarray(minus)) / (2 * h)
        assert_finite(np.asarray(d))
        np.testing.assert_allclose(d, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))


def test_mahalanobis_gradient_at_zero_distance():
    """At `T_other = T` exactly (identity frames: `eps` is exactly 0) the gradient is zero,
    not NaN (double where around sqrt). For other frames `T^-1 T` rounds to `eps ~ 1e-16`,
    where the distance's gradient is a unit direction, whitened: finite and bounded by
    `|Sigma^-1/2|`; the squared distance's gradient vanishes to rounding."""
    rng = np.random.default_rng(22)
    T, S, *_ = _arguments(rng)
    bound = np.sqrt(np.linalg.eigvalsh(S).min() ** -1) * 1.01

    def distance(x, frame, squared):
        return U.mahalanobis(frame, S, jf.se3.retract(frame, x), squared=squared)

    gradient_of = jax.jit(jax.grad(distance), static_argnums=2)  # one compile per `squared`
    for frame, squared in ((np.eye(4), False), (np.eye(4), True), (T, False), (T, True)):
        gradient = np.asarray(gradient_of(jnp.zeros(6), frame, squared))
        assert_finite(gradient)
        if frame is not T:
            np.testing.assert_array_equal(gradient, np.zeros(6))
        elif squared:
            assert np.abs(gradient).max() < 1e-10
        else:  # |d eps / dx| = 1 at x = 0 (Jr^-1(0) = I)
            assert np.linalg.norm(gradient) <= bound


@pytest.mark.parametrize("name", CALLS)
def test_float32_stays_float32(name):
    args = [jnp.asarray(a, jnp.float32) for a in _arguments(np.random.default_rng(23))]
    for leaf in jax.tree_util.tree_leaves(CALLS[name](*args)):
        assert leaf.dtype == jnp.float32, name
        assert_finite(leaf, name)
    if name == "sample":  # float32 and float64 draws of one key differ
        return
    float64 = CALLS[name](*(a.astype(jnp.float64) for a in args))
    for x, y in zip(
        jax.tree_util.tree_leaves(CALLS[name](*args)),
        jax.tree_util.tree_leaves(float64),
        strict=True,
    ):
        scale = max(1.0, float(np.abs(y).max()))
        np.testing.assert_allclose(x, y, atol=1e-4 * scale, rtol=1e-4)


T4, S6 = np.eye(4), 0.01 * np.eye(6)

ERRORS = [
    (
        lambda: U.compose(np.eye(3), S6, T4, S6),
        ValueError,
        r"T_a must have shape \(\.\.\., 4, 4\), got \(3, 3\)",
    ),
    (
        lambda: U.compose(T4, S6, T4, np.eye(5)),
        ValueError,
        r"Sigma_b must have shape \(\.\.\., 6, 6\), got \(5, 5\)",
    ),
    (
        lambda: U.compose(np.stack([T4] * 2), np.stack([S6] * 3), T4, S6),
        ValueError,
        r"batch dimensions do not broadcast: T_a \(2, 4, 4\), Sigma_a \(3, 6, 6\)",
    ),
    (lambda: U.compose(T4, S6 > 0, T4, S6), TypeError, "Sigma_a must have a real floating"),
    (
        lambda: U.compose(T4, S6, T4, S6, order=2),
        ValueError,
        r"order must be one of \(1, 4\), got 2",
    ),
    (
        lambda: U.compose(T4, S6, T4, S6, order=4, Sigma_ab=S6),
        ValueError,
        "Sigma_ab .* order=1 only",
    ),
    (
        lambda: U.compose(T4, S6, T4, S6, Sigma_ab=np.eye(3)),
        ValueError,
        r"Sigma_ab must have shape",
    ),
    (lambda: U.relative(T4, S6, T4, S6, order=3), ValueError, "order must be one of"),
    (lambda: U.relative(T4, S6, np.eye(3), S6), ValueError, r"T_b must have shape"),
    (
        lambda: U.invert(T4, np.eye(6)[:3]),
        ValueError,
        r"Sigma must have shape \(\.\.\., 6, 6\), got \(3, 6\)",
    ),
    (
        lambda: U.fuse(T4, S6),
        ValueError,
        r"shapes \(\.\.\., N, 4, 4\) and \(\.\.\., N, 6, 6\) with one N, got \(4, 4\)",
    ),
    (
        lambda: U.fuse(np.stack([T4] * 2), np.stack([S6] * 3)),
        ValueError,
        r"with one N, got \(2, 4, 4\) and \(3, 6, 6\)",
    ),
    (
        lambda: U.fuse(np.stack([T4] * 2), np.stack([S6] * 2), iterations=0),
        ValueError,
        "iterations must be >= 1, got 0",
    ),
    (
        lambda: U.mahalanobis(T4, S6, np.eye(4)[:3]),
        ValueError,
        r"T_other must have shape \(\.\.\., 4, 4\), got \(3, 4\)",
    ),
    (lambda: U.mahalanobis(T4, S6 + 1j, T4), TypeError, "Sigma must have a real floating"),
    (lambda: U.sample(jax.random.key(0), T4, np.eye(5)), ValueError, r"Sigma must have shape"),
    (
        lambda: C.to_colmap_rigid3d_covariance(T4, np.zeros(6)),
        ValueError,
        r"Sigma must have shape \(\.\.\., 6, 6\), got \(6,\)",
    ),
    (lambda: C.from_colmap_rigid3d_covariance(np.eye(3), S6), ValueError, r"T must have shape"),
    (lambda: C.from_gtsam_pose3_covariance(np.eye(3)), ValueError, r"Sigma_gtsam must have shape"),
]


@pytest.mark.parametrize("call, error, match", ERRORS)
def test_bad_input_raises(call, error, match):
    with pytest.raises(error, match=match):
        call()


def test_errors_under_jit():
    with pytest.raises(ValueError, match="Sigma_a must have shape"):
        jax.jit(lambda T: U.compose(T, np.eye(5), T, S6))(T4)
    with pytest.raises(ValueError, match="T_other must have shape"):
        jax.vmap(lambda T: U.mahalanobis(T, S6, T[:3]))(np.stack([T4] * 2))


@pytest.mark.float64("central differences of float64 gradients to 1e-5")
def test_fuse_second_derivatives_match_central_differences():
    """`jax.hessian` of a loss of the fused frame against central differences of its gradient:
    the implicit derivative is itself differentiated as the minimiser's."""
    rng = np.random.default_rng(7)
    T = jf.se3.exp(jnp.asarray(0.3 * rng.normal(size=(3, 6))))
    Sigma = jnp.asarray(np.stack([s * np.eye(6) for s in (0.01, 0.02, 0.03)]))
    C = jnp.asarray(rng.normal(size=(4, 4)))

    def loss(eps):
        fused, _ = jf.uncertain.fuse(jf.se3.retract(T, eps), Sigma, iterations=30)
        return jnp.sum(C * fused)

    eps0 = jnp.zeros((3, 6))
    central = finite_difference_jacobian(jax.jit(jax.grad(loss)), eps0, h=1e-5)
    np.testing.assert_allclose(jax.hessian(loss)(eps0), central, rtol=1e-5, atol=1e-7)

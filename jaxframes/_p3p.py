"""The minimal absolute pose: three world points and their bearings (P3P).

The method is Persson and Nordberg's "Lambda Twist" (ECCV 2018): with unit bearings `y_i`,
depths `l_i` and world distances `a_ij = |x_i - x_j|^2`, the law of cosines gives three
quadrics `Q_ij(l) = l_i^2 + l_j^2 - 2 (y_i . y_j) l_i l_j = a_ij` in the depths. Two
homogeneous combinations, `D1 = a23 M12 - a12 M23` and `D2 = a23 M13 - a13 M23` (`M_ij` the
matrix of `Q_ij`), vanish on every solution, and so does every member of their pencil
`D1 + g D2`. A root of the cubic `det(D1 + g D2) = 0` gives a degenerate member: a pair of
planes through the origin, from its two non-zero eigenvalues (opposite signs) and their
eigenvectors. On each plane the depths are a two-parameter family; one more combination of
the quadrics fixes their direction (a homogeneous quadratic), the quadrics' sum their scale.
That yields up to four solutions, polished by a Newton step on the three quadrics, and the pose
follows from the three camera-frame points by matching orthonormal frames.

Unlike the paper, which takes one root of the cubic by Newton's method, all real roots are
computed (Cardano's and Viete's forms, each polished by Newton steps) and the one whose
degenerate conic is most clearly a real plane pair is used; the two planes' directions are
solved in an orthonormal basis of each plane, so no depth is divided by another.

Nearly parallel bearings (distant or nearly collinear points) make `y_i . y_j` close to 1, and
its rounding dominates: in float32 it leaves `1 - y_i . y_j` few correct digits. So the
quadrics are written in the versines `v_ij = 1 - y_i . y_j = |y_i - y_j|^2 / 2` (exact to
rounding), `Q_ij = (l_i - l_j)^2 + 2 v_ij l_i l_j`, and in the unknowns `m = (l_1, l_2 - l_1,
l_3 - l_1)`, where every entry of their matrices is a versine or a constant; the depths are
`l = (m_1, m_1 + m_2, m_1 + m_3)` (benchmarks/NOTES.md, "ransac").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._frames import _assemble
from ._matrix import adjugate3, cross, det3, dot, eye_like, matmul, matvec, transpose
from ._numerics import eps, safe_norm
from ._validation import align_batch, as_float_arrays, check_trailing_shape

__all__ = ["p3p"]

# Pairs (i, j) of the three quadrics, in the order 12, 13, 23.
_PAIRS = ((0, 1), (0, 2), (1, 2))


def _unit(x: jax.Array) -> jax.Array:
    return x / safe_norm(x, keepdims=True)


def _symmetric(e00, e11, e22, e01, e02, e12) -> jax.Array:
    """(..., 3, 3) symmetric matrices from their six entries."""
    rows = ((e00, e01, e02), (e01, e11, e12), (e02, e12, e22))
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def _quadrics(v: jax.Array) -> list[jax.Array]:
    """The matrices of `Q_12, Q_13, Q_23` in the differences `m = (l_1, l_2 - l_1, l_3 - l_1)`
    from the versines `v` (..., 3): `Q_ij = (l_i - l_j)^2 + 2 v_ij l_i l_j`, every entry a
    versine or a constant (module docstring)."""
    v12, v13, v23 = v[..., 0], v[..., 1], v[..., 2]
    zero, one = jnp.zeros_like(v12), jnp.ones_like(v12)
    return [
        _symmetric(2 * v12, one, zero, v12, zero, zero),
        _symmetric(2 * v13, zero, one, zero, v13, zero),
        _symmetric(2 * v23, one, one, v23, v23, v23 - 1),
    ]


def _det_columns(a: jax.Array, b: jax.Array, c: jax.Array) -> jax.Array:
    """`det([a b c])` of (..., 3) columns."""
    return dot(a, cross(b, c))


def _cubic_coefficients(D1: jax.Array, D2: jax.Array) -> list[jax.Array]:
    """`[k0, k1, k2, k3]` of `det(D1 + g D2) = k0 + k1 g + k2 g^2 + k3 g^3` (the determinant is
    linear in each column)."""
    a = [D1[..., :, k] for k in range(3)]
    b = [D2[..., :, k] for k in range(3)]
    k1 = _det_columns(b[0], a[1], a[2]) + _det_columns(a[0], b[1], a[2])
    k1 = k1 + _det_columns(a[0], a[1], b[2])
    k2 = _det_columns(a[0], b[1], b[2]) + _det_columns(b[0], a[1], b[2])
    k2 = k2 + _det_columns(b[0], b[1], a[2])
    return [_det_columns(*a), k1, k2, _det_columns(*b)]


def _cubic_roots(k: list[jax.Array]) -> jax.Array:
    """(..., 3) real roots of `k0 + k1 g + k2 g^2 + k3 g^3` with `|k3| >= |k0|` (so the roots
    are bounded): Viete's three where there are three, else Cardano's one repeated; each
    polished by two Newton steps on the cubic itself."""
    k0, k1, k2, k3 = k
    A, B, C = k2 / k3, k1 / k3, k0 / k3
    # g = s - A / 3 gives s^3 + p s + q = 0.
    p = B - A * A / 3
    q = 2 * A * A * A / 27 - A * B / 3 + C
    three = 4 * p * p * p + 27 * q * q < 0  # three real roots (then p < 0)
    safe_p = jnp.where(three, p, -1.0)
    r = 2 * jnp.sqrt(-safe_p / 3)
    angle = jnp.arccos(jnp.clip(3 * q / (safe_p * r), -1.0, 1.0)) / 3
    viete = [r * jnp.cos(angle - 2 * jnp.pi * m / 3) for m in range(3)]
    # One real root: s = u - p / (3 u), u^3 = -q/2 - sign(q) sqrt(q^2/4 + p^3/27) (no
    # cancellation in u).
    root = jnp.sqrt(jnp.maximum(q * q / 4 + p * p * p / 27, 0.0))
    u = jnp.cbrt(-q / 2 - jnp.where(q < 0, -1.0, 1.0) * root)
    cardano = jnp.where(u == 0, 0.0, u - p / (3 * jnp.where(u == 0, 1.0, u)))
    g = jnp.stack([jnp.where(three, v, cardano) for v in viete], axis=-1) - (A / 3)[..., None]
    kk = [x[..., None] for x in k]
    for _ in range(2):
        value = kk[0] + g * (kk[1] + g * (kk[2] + g * kk[3]))
        slope = kk[1] + g * (2 * kk[2] + g * 3 * kk[3])
        g = jnp.where(slope != 0, g - value / jnp.where(slope != 0, slope, 1.0), g)
    return g


def _eigenvector(D: jax.Array, sigma: jax.Array) -> jax.Array:
    """(..., 3) unit eigenvector of symmetric `D` for its simple eigenvalue `sigma`: the
    largest cross product of two rows of `D - sigma I` (which has rank 2)."""
    M = D - sigma[..., None, None] * eye_like(D)
    candidates = [cross(M[..., 0, :], M[..., 1, :]), cross(M[..., 0, :], M[..., 2, :])]
    candidates.append(cross(M[..., 1, :], M[..., 2, :]))
    norms = jnp.stack([dot(v, v) for v in candidates], axis=-1)
    best = jnp.argmax(norms, axis=-1)[..., None]
    return _unit(jnp.where(best == 0, candidates[0], jnp.where(best == 1, *candidates[1:])))


def _plane_pair(D1: jax.Array, D2: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The degenerate member of the pencil `D1 + g D2` that is a real pair of planes:
    `(..., 2, 3)` their normals, `(...)` whether one was found, and the member itself."""
    k = _cubic_coefficients(D1, D2)
    # Solve in g or, with the cubic reversed, in 1 / g: whichever has the bounded roots.
    reverse = jnp.abs(k[0]) > jnp.abs(k[3])
    roots = _cubic_roots([jnp.where(reverse, k[3 - m], k[m]) for m in range(4)])
    first = jnp.where(reverse[..., None, None, None], D2[..., None, :, :], D1[..., None, :, :])
    second = jnp.where(reverse[..., None, None, None], D1[..., None, :, :], D2[..., None, :, :])
    members = first + roots[..., None, None] * second  # (..., 3, 3, 3)
    # With one eigenvalue zero, the other two solve s^2 - tr s + m = 0 (m the sum of the
    # principal 2x2 minors): a real plane pair where m < 0. Score how clearly: -m / (s1 - s2)^2.
    d = [[members[..., i, j] for j in range(3)] for i in range(3)]
    tr = d[0][0] + d[1][1] + d[2][2]
    m = d[0][0] * d[1][1] - d[0][1] ** 2 + d[0][0] * d[2][2] - d[0][2] ** 2
    m = m + d[1][1] * d[2][2] - d[1][2] ** 2
    gap = tr * tr - 4 * m
    score = jnp.where(jnp.isfinite(m) & (m < 0), -m / jnp.where(gap > 0, gap, 1.0), -1.0)
    best = jnp.argmax(score, axis=-1)
    D0 = jnp.take_along_axis(members, best[..., None, None, None], axis=-3)[..., 0, :, :]
    tr, m = [jnp.take_along_axis(x, best[..., None], axis=-1)[..., 0] for x in (tr, m)]
    found = jnp.take_along_axis(score, best[..., None], axis=-1)[..., 0] > 0
    m = jnp.where(found, m, -1.0)
    s1 = (tr + jnp.sqrt(jnp.maximum(tr * tr - 4 * m, 0.0))) / 2  # > 0
    s2 = m / s1  # < 0, without the cancellation of (tr - sqrt) / 2
    e1, e2 = _eigenvector(D0, s1), _eigenvector(D0, s2)
    # l^T D0 l = s1 (e1.l)^2 + s2 (e2.l)^2 = 0 on the planes (sqrt(s1) e1 +- sqrt(-s2) e2).l = 0.
    a, b = jnp.sqrt(s1)[..., None] * e1, jnp.sqrt(-s2)[..., None] * e2
    return jnp.stack([a + b, a - b], axis=-2), found, D0


def _plane_basis(n: jax.Array) -> tuple[jax.Array, jax.Array]:
    """An orthonormal basis `(u, v)` of the plane with normal `n` (..., 3)."""
    n = _unit(n)
    axis = jnp.argmin(jnp.abs(n), axis=-1)
    e = jax.nn.one_hot(axis, 3, dtype=n.dtype)
    u = _unit(cross(n, e))
    return u, cross(n, u)


def _form(x: jax.Array, M: jax.Array, y: jax.Array) -> jax.Array:
    """`x^T M y` of (..., 3) vectors and (..., 3, 3) matrices."""
    return dot(x, matvec(M, y))


def _depths_on_planes(normals, Q, a) -> tuple[jax.Array, jax.Array]:
    """(..., 4, 3) candidate depths (two per plane) and (..., 4) whether each is real and
    positive. `normals` (..., 2, 3) and the quadrics `Q` (`_quadrics`) in the differences `m`;
    `a` (..., 3) the squared distances, in the pair order 12, 13, 23."""
    # a13 Q23 - a23 Q13 = 0 (like D2) fixes the direction within a plane; the quadrics' sum
    # (each is >= 0) the scale.
    G = a[..., 1, None, None] * Q[2] - a[..., 2, None, None] * Q[1]
    total = Q[0] + Q[1] + Q[2]
    depths, valid = [], []
    for plane in range(2):
        u, v = _plane_basis(normals[..., plane, :])
        # G00 al^2 + 2 G01 al be + G11 be^2 = 0 for m = al u + be v.
        G00, G01, G11 = (_form(x, G, y) for x, y in ((u, u), (u, v), (v, v)))
        disc = G01 * G01 - G00 * G11
        w = -G01 - jnp.where(G01 < 0, -1.0, 1.0) * jnp.sqrt(jnp.maximum(disc, 0.0))
        # A double root rounds to either side of disc = 0: accept a slightly negative one.
        near = jnp.sqrt(eps(disc.dtype)) * (G01 * G01 + jnp.abs(G00 * G11))
        for al, be in ((w, G00), (G11, w)):
            m = al[..., None] * u + be[..., None] * v
            q = _form(m, total, m)
            lam = jnp.stack([m[..., 0], m[..., 0] + m[..., 1], m[..., 0] + m[..., 2]], axis=-1)
            scale = jnp.sqrt(jnp.sum(a, axis=-1) / jnp.where(q > 0, q, 1.0))
            scale = jnp.where(jnp.sum(lam, axis=-1) < 0, -scale, scale)
            lam = lam * scale[..., None]
            depths.append(lam)
            valid.append((disc >= -near) & (q > 0) & jnp.all(lam > 0, axis=-1))
    return jnp.stack(depths, axis=-2), jnp.stack(valid, axis=-1)


def _misfit(depths: jax.Array, v: jax.Array, a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`Q_ij(l) - a_ij` (..., 3) and its Jacobian (..., 3, 3) in the depths, from the versines
    `v_ij = 1 - y_i . y_j`: `Q_ij = (l_i - l_j)^2 + 2 v_ij l_i l_j`, without the cancellation of
    `l_i^2 + l_j^2` against `2 c_ij l_i l_j` for nearly parallel bearings."""
    rows, residuals = [], []
    for k, (i, j) in enumerate(_PAIRS):
        li, lj, vk = depths[..., i], depths[..., j], v[..., k]
        gap = li - lj
        residuals.append(gap * gap + 2 * vk * li * lj - a[..., k])
        row = [jnp.zeros_like(li)] * 3
        row[i], row[j] = 2 * (gap + vk * lj), 2 * (vk * li - gap)
        rows.append(jnp.stack(row, axis=-1))
    return jnp.stack(residuals, axis=-1), jnp.stack(rows, axis=-2)


def _newton_step(J: jax.Array, r: jax.Array) -> jax.Array:
    """`J^-1 r` of (..., 3, 3) Jacobians and (..., 3) misfits, by the adjugate."""
    return jnp.sum(adjugate3(J) * r[..., None, :], axis=-1) / det3(J)[..., None]


def _polish(depths: jax.Array, v: jax.Array, a: jax.Array, steps: int) -> jax.Array:
    """Newton steps on `Q_ij(l) = a_ij` (three equations, three unknowns), each taken only where
    it decreases the misfit (near a double root the Jacobian is nearly singular)."""
    r: jax.Array
    J: jax.Array
    r, J = _misfit(depths, v, a)
    for _ in range(steps):
        moved = depths - _newton_step(J, r)
        r_moved, J_moved = _misfit(moved, v, a)
        better = (dot(r_moved, r_moved) < dot(r, r))[..., None]
        depths = jnp.where(better, moved, depths)
        r = jnp.where(better, r_moved, r)
        J = jnp.where(better[..., None], J_moved, J)
    return depths


def _frame(p0: jax.Array, p1: jax.Array, p2: jax.Array) -> jax.Array:
    """(..., 3, 3) orthonormal frame (columns) of a triangle: its first edge, the in-plane
    normal to it, and the triangle's normal."""
    e1 = _unit(p1 - p0)
    e3 = _unit(cross(p1 - p0, p2 - p0))
    return jnp.stack([e1, cross(e3, e1), e3], axis=-1)


def p3p(points_world: ArrayLike, bearings: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """All camera poses that see three world points along three given rays (P3P).

    Persson and Nordberg's Lambda Twist (ECCV 2018; module docstring): up to four solutions,
    each polished by a Newton step on the depths, vectorised over any leading axes. The
    minimal solver inside `pose.ransac`; for a pose from pixels, get the bearings with
    `camera.unproject(K, pixels, 1.0)` (distortion removed there).

    Args:
      points_world: (..., 3, 3) three world points (rows).
      bearings: (..., 3, 3) their directions in the camera frame (rows; any positive length,
        pointing from the camera centre towards the points).

    Returns:
      `(T_cam_world, valid)`: (..., 4, 4, 4) world-to-camera poses and (..., 4) booleans,
      true for a real solution with the three points in front of the camera. Invalid entries
      hold the identity. Solutions may repeat (a double root gives one twice). Collinear or
      coincident world points, parallel bearings or non-finite input give no valid solution.

    Raises:
      ValueError: shapes other than (..., 3, 3), or batch axes that do not broadcast.
      TypeError: a non-float array argument.
    """
    X, y = as_float_arrays(points_world=points_world, bearings=bearings)
    check_trailing_shape(X, "points_world", (3, 3))
    check_trailing_shape(y, "bearings", (3, 3))
    X, y = align_batch((X, 2, "points_world"), (y, 2, "bearings"))
    batch = jnp.broadcast_shapes(X.shape[:-2], y.shape[:-2])
    return _p3p(jnp.broadcast_to(X, batch + (3, 3)), jnp.broadcast_to(y, batch + (3, 3)))


def _implicit_depths(depths: jax.Array, ok: jax.Array, v: jax.Array, a: jax.Array) -> jax.Array:
    """The (held) solved `depths` (..., 4, 3), with the derivative that the implicit function
    theorem gives them: `dl = -J^-1 dr`, `r = Q(l) - a` the misfit of the quadrics in the
    versines `v` and squared distances `a` (..., 3), `J` its Jacobian in the depths. Only where
    `ok` and `J` is regular; the value is `depths` itself."""
    r, J = _misfit(depths, v[..., None, :], a[..., None, :])
    J = jax.lax.stop_gradient(J)
    regular = ok & (det3(J) != 0)
    J = jnp.where(regular[..., None, None], J, eye_like(J))
    step = _newton_step(J, r)
    return depths - (step - jax.lax.stop_gradient(step))


def _p3p(X: jax.Array, y: jax.Array, derivatives: bool = True) -> tuple[jax.Array, jax.Array]:
    """`p3p` on checked (..., 3, 3) arrays of one dtype and batch shape.

    Derivatives: the solve (cubic, plane pair, polish) runs on held inputs and the depths take
    their implicit derivative (`_implicit_depths`); the pose follows from them by autodiff.
    Autodiff through the solve gave NaN (square roots and arc-cosines at their branch points,
    selects between roots), and every solution's derivative reaches the shared inputs, so the
    solutions that are not valid are evaluated on stand-in points. `derivatives=False` (the
    sampling loop of `ransac`, whose inputs are held) leaves that out; the values are the same.
    """
    y = _unit(y)
    # 1 - y_i . y_j to full relative precision, however parallel the bearings.
    v = jnp.stack(
        [dot(y[..., i, :] - y[..., j, :], y[..., i, :] - y[..., j, :]) / 2 for i, j in _PAIRS],
        axis=-1,
    )
    d = [X[..., i, :] - X[..., j, :] for i, j in _PAIRS]
    a = jnp.stack([dot(w, w) for w in d], axis=-1)
    v_held, a_held = jax.lax.stop_gradient((v, a))
    Q = _quadrics(v_held)
    D1 = a_held[..., 2, None, None] * Q[0] - a_held[..., 0, None, None] * Q[2]
    D2 = a_held[..., 2, None, None] * Q[1] - a_held[..., 1, None, None] * Q[2]
    normals, found, _ = _plane_pair(D1, D2)
    depths, valid = _depths_on_planes(normals, Q, a_held)
    depths = _polish(depths, v_held[..., None, :], a_held[..., None, :], steps=1)
    # The polished depths must still solve the quadrics: a filter against spurious roots (whose
    # misfit is of the order of the distances), loose enough for the rounding of nearly
    # parallel bearings (1 - y_i . y_j is small) in float32.
    misfit, _ = _misfit(depths, v_held[..., None, :], a_held[..., None, :])
    tolerance = eps(X.dtype) ** (1 / 3) * jnp.sum(a_held, axis=-1, keepdims=True)
    solved = jnp.all(jnp.abs(misfit) <= tolerance[..., None], axis=-1)
    # World points on a line leave the rotation about it free: no solution.
    area = safe_norm(cross(d[0], d[1]))
    spread = jnp.sqrt(jnp.sum(a, axis=-1))
    proper = area > jnp.sqrt(eps(X.dtype)) * spread * spread
    ok = found[..., None] & valid & solved & proper[..., None]
    if derivatives:
        depths = _implicit_depths(jnp.where(ok[..., None], depths, 1.0), ok, v, a)
    P = depths[..., None] * y[..., None, :, :]  # (..., 4, 3, 3) camera-frame points
    Xs = jnp.broadcast_to(X[..., None, :, :], P.shape)
    if derivatives:  # the unit axes' tips (a proper triangle) where no solution is valid
        P, Xs = (jnp.where(ok[..., None, None], Z, eye_like(Z)) for Z in (P, Xs))
    F_cam = _frame(P[..., 0, :], P[..., 1, :], P[..., 2, :])
    F_world = _frame(Xs[..., 0, :], Xs[..., 1, :], Xs[..., 2, :])
    R = matmul(F_cam, transpose(F_world))
    t = jnp.mean(P, axis=-2) - matvec(R, jnp.mean(Xs, axis=-2))
    ok = ok & jnp.all(jnp.isfinite(R), axis=(-2, -1)) & jnp.all(jnp.isfinite(t), axis=-1)
    T = _assemble(R, t)
    T = jnp.where(ok[..., None, None], T, jnp.eye(4, dtype=T.dtype))
    return T, ok

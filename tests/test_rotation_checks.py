"""`jaxframes.checked` on the functions that assume a rotation matrix.

`quaternion.from_matrix` (`so3.to_quaternion`), `so3.to_quaternion_xyzw`, `so3.log`
(`so3.to_rotvec`) and `so3.to_euler` report a matrix with `det R <= 0` or an entry of
`R^T R - I` beyond `sqrt(eps)` of its dtype, the test that `is_rigid` makes of a frame's 3x3
block. Good matrices are rotations from SciPy (float64, rounded to the dtype) and from
jaxframes' own `so3.exp` in the dtype, near the identity and near pi included; bad ones are
reflections, scaled, sheared, singular and NaN matrices.
"""

from __future__ import annotations

import functools

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest
from _samples import DTYPES, assert_close, rotvecs
from jax.experimental import checkify
from scipy.spatial.transform import Rotation

import jaxframes as jf
from jaxframes import quaternion, se3, so3

# name -> (function of R, the name its message carries)
FUNCTIONS = {
    "quaternion.from_matrix": (quaternion.from_matrix, "quaternion.from_matrix"),
    "so3.to_quaternion": (so3.to_quaternion, "so3.to_quaternion"),
    "so3.to_quaternion_xyzw": (so3.to_quaternion_xyzw, "so3.to_quaternion"),
    "so3.log": (so3.log, "so3.log"),
    "so3.to_rotvec": (so3.to_rotvec, "so3.log"),
    "so3.to_euler": (lambda R: so3.to_euler(R, "zyx"), "so3.to_euler"),
    "se3.log": (lambda R: se3.log(jf.from_rotation_translation(R, R[..., 0])), "se3.log"),
}


def _eps(dtype) -> float:
    return float(np.finfo(dtype).eps)


def _good(dtype) -> np.ndarray:
    """(n, 3, 3) rotations in dtype: uniform, near the identity, near pi, the delicate angles
    (0 and pi exactly included), exact half-turns and axis permutations, and the output of
    so3.exp computed in dtype itself."""
    rng = np.random.default_rng(11)
    phi = np.concatenate([rotvecs(rng, 64, kind) for kind in ("uniform", "tiny", "near_pi")])
    phi = np.concatenate([phi, rotvecs(rng, 18, "delicate")])
    scipy = Rotation.from_rotvec(phi).as_matrix()
    exact = np.array(
        [
            np.eye(3),
            np.diag([1.0, -1, -1]),
            np.diag([-1.0, 1, -1]),
            np.diag([-1.0, -1, 1]),
            [[0, 1, 0], [0, 0, 1], [1, 0, 0]],
            [[0, 0, 1], [0, -1, 0], [1, 0, 0]],
        ]
    )
    own = np.asarray(jax.jit(so3.exp)(phi.astype(dtype)))
    return np.concatenate([scipy.astype(dtype), exact.astype(dtype), own])


def _bad(dtype) -> dict[str, np.ndarray]:
    """Matrices that are not rotations, by kind; each a (3, 3) array in dtype."""
    R = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    shear = np.eye(3)
    shear[0, 1] = 1e-2
    bad = {
        "reflection diag(1, 1, -1)": np.diag([1.0, 1, -1]),
        "-I": -np.eye(3),
        "a rotation with a column negated": R * [1, -1, 1],
        "a rotation scaled by 1.01": 1.01 * R,
        "a rotation scaled by 0.5": 0.5 * R,
        "a sheared rotation": R @ shear,
        "zero": np.zeros((3, 3)),
        "rank 2": R * [1, 1, 0],
        "NaN": np.full((3, 3), np.nan),
        # 2 sqrt(eps) off on the diagonal of R^T R: just beyond the tolerance.
        "a rotation scaled by 1 + sqrt(eps)": (1 + _eps(dtype) ** 0.5) * R,
    }
    return {name: M.astype(dtype) for name, M in bad.items()}


@functools.cache
def _checked(name, vmapped=False):
    fn = FUNCTIONS[name][0]
    return jax.jit(jax.vmap(jf.checked(fn)) if vmapped else jf.checked(fn))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_rotations_are_not_reported(name, dtype):
    fn = FUNCTIONS[name][0]
    R = _good(dtype)
    err, out = _checked(name)(R)
    assert err.get() is None, err.get()
    assert out.dtype == dtype
    # The same values as the unchecked function, up to fusion's reordering of roundings.
    assert_close(out, jax.jit(fn)(R), 8 * _eps(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_non_rotations_are_reported_under_jit(name, dtype):
    where = FUNCTIONS[name][1]
    for kind, M in _bad(dtype).items():
        # One bad matrix among good ones.
        R = np.concatenate([_good(dtype)[:5], M[None]])
        err, _ = _checked(name)(R)
        message = err.get()
        assert message is not None, f"{name}: {kind} not reported"
        assert where in message and "not a rotation matrix" in message, message
        with pytest.raises(checkify.JaxRuntimeError, match="not a rotation matrix"):
            err.throw()


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_non_rotations_are_reported_under_vmap(name, dtype):
    good = _good(dtype)[:2]
    for kind, M in _bad(dtype).items():
        err, _ = _checked(name, vmapped=True)(np.stack([good[0], M, good[1]]))
        message = err.get()
        assert message is not None and "index 1" in message, f"{name}, {kind}: {message}"
        assert "not a rotation matrix" in message, message
    err, _ = _checked(name, vmapped=True)(_good(dtype))
    assert err.get() is None, err.get()


def test_the_message_gives_the_worst_values():
    err, _ = _checked("so3.log")(np.stack([np.eye(3), np.diag([1.0, 1, -1]), 2 * np.eye(3)]))
    message = err.get()
    assert "max |R^T R - I| = 3.0" in message and "min det R = -1.0" in message, message


def test_the_tolerance_depends_on_the_dtype():
    """sqrt(eps): an R^T R off by 2e-6 is a rotation in float32 (3.5e-4), not in float64
    (1.5e-8); off by 0.5 sqrt(eps) it passes in both."""
    R = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    err, _ = _checked("so3.log")((1 + 1e-6) * R.astype(np.float32))
    assert err.get() is None
    err, _ = _checked("so3.log")((1 + 1e-6) * R)
    assert "not a rotation matrix" in err.get()
    for dtype in DTYPES:
        err, _ = _checked("so3.log")(((1 + 0.25 * _eps(dtype) ** 0.5) * R).astype(dtype))
        assert err.get() is None


@pytest.mark.parametrize("dtype", DTYPES)
def test_the_check_agrees_with_is_rigid(dtype):
    """The rotation check is is_rigid's test of the 3x3 block (the check of invert_rigid)."""
    matrices = np.concatenate([_good(dtype), np.stack(list(_bad(dtype).values()))])
    T = np.broadcast_to(np.eye(4, dtype=dtype), (len(matrices), 4, 4)).copy()
    T[:, :3, :3] = matrices
    rigid = np.asarray(jax.jit(jf.is_rigid)(T))
    checked_invert_rigid = jax.jit(jax.vmap(jf.checked(jf.invert_rigid)))
    err_log, _ = _checked("so3.log", vmapped=True)(matrices)
    err_invert, _ = checked_invert_rigid(T)
    # Under vmap the message names every failing index.
    for message in (err_log.get() or "", err_invert.get() or ""):
        reported = np.array([f"at mapped index {i}:" in message for i in range(len(T))])
        np.testing.assert_array_equal(reported, ~rigid)
    assert not np.all(rigid) and np.any(rigid)


def _primitives(jaxpr) -> set[str]:
    """The names of the primitives in jaxpr and in the jaxprs its equations hold (loops,
    conditionals, custom derivatives)."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for value in eqn.params.values():
            for item in value if isinstance(value, (tuple, list)) else (value,):
                if isinstance(item, jax.extend.core.ClosedJaxpr):
                    names |= _primitives(item.jaxpr)
                elif isinstance(item, jax.extend.core.Jaxpr):
                    names |= _primitives(item)
    return names


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_nothing_is_added_outside_checked(name):
    fn = FUNCTIONS[name][0]
    bad = np.diag([1.0, 1, -1])
    # A plain checkify sees no check, and the traced program has no check primitive...
    err, _ = jax.jit(checkify.checkify(fn, errors=checkify.user_checks))(bad)
    assert err.get() is None
    # (A new function for each trace: make_jaxpr caches traces by function.)
    assert "check" not in _primitives(jax.make_jaxpr(lambda R: fn(R))(bad).jaxpr)
    # ... which it has inside checked (so the test above can fail).
    with jf._checking._checks_on():
        assert "check" in _primitives(jax.make_jaxpr(lambda R: fn(R))(bad).jaxpr)


def test_checks_compose_with_grad():
    """The checked function's gradient is the plain gradient (the check adds no term)."""
    R = jnp.asarray(Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix())

    def loss(R):
        return jnp.sum(so3.log(R) ** 2)

    err, g = jax.jit(jf.checked(jax.grad(loss)))(R)
    assert err.get() is None
    assert_close(g, jax.jit(jax.grad(loss))(R), 1e-15)

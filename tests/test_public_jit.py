"""Plain calls of the public functions dispatch one compiled program (`jaxframes._jit.public`).

For every wrapped public function: a direct call (jitted) and a call inside the caller's `jit`
(`chex.variants`) equal the plain function; the same errors are raised; `jit`, `vmap` and
`grad` trace the plain function; lists and jax arrays are accepted; `checked` still checks.
"""

from __future__ import annotations

import functools
import inspect

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized

import jaxframes as jf
from jaxframes import _jit

pytestmark = pytest.mark.float64("compares compiled and plain results to 1e-12")

_NAMESPACES = {
    "jf": jf,
    "so3": jf.so3,
    "se3": jf.se3,
    "so2": jf.so2,
    "se2": jf.se2,
    "sim3": jf.sim3,
    "uncertain": jf.uncertain,
    "quaternion": jf.quaternion,
    "camera": jf.camera,
    "optim": jf.optim,
    "pose": jf.pose,
}


def _wrapped_functions() -> dict[str, object]:
    """Every public function that `_jit.public` wraps, by its first public name."""
    found: dict[str, object] = {}
    seen = set()
    for prefix, module in _NAMESPACES.items():
        for name in module.__all__:
            fn = getattr(module, name)
            if getattr(fn, "__wrapped__", None) is not None and id(fn) not in seen:
                seen.add(id(fn))
                found[f"{prefix}.{name}"] = fn
    return found


WRAPPED = _wrapped_functions()

_rng = np.random.default_rng(0)
_R = np.asarray(jf.so3.exp(np.array([0.3, -0.2, 0.5])))
_R2 = np.asarray(jf.so3.exp(np.array([-0.1, 0.7, 0.2])))
_T = np.asarray(jf.se3.exp(np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5])))
_T2 = np.asarray(jf.se3.exp(np.array([-1.0, 0.2, 0.1, -0.1, 0.7, 0.2])))
_q = np.array([0.8, 0.2, -0.4, 0.4]) / np.linalg.norm([0.8, 0.2, -0.4, 0.4])
_q2 = np.array([0.1, -0.7, 0.5, 0.5]) / np.linalg.norm([0.1, -0.7, 0.5, 0.5])
_K = np.array([[500.0, 0.0, 320.0], [0.0, 480.0, 240.0], [0.0, 0.0, 1.0]])
# Six points in front of the camera `_T`, their camera-frame coordinates and their pixels.
_pose_points = np.array(
    [
        [0.1, 0.2, 0.3],
        [-0.4, 0.1, 0.2],
        [0.3, -0.3, -0.1],
        [0.0, 0.5, -0.4],
        [0.6, 0.0, 0.1],
        [-0.2, -0.5, 0.4],
    ]
)
_pose_cam = np.asarray(jf.apply(_T, _pose_points))
_pose_pixels = np.asarray(jf.camera.project(_K, _pose_cam))
_R2d = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
_T2d = np.array([[np.cos(0.7), -np.sin(0.7), 0.5], [np.sin(0.7), np.cos(0.7), -1.0], [0, 0, 1.0]])
_p = np.array([0.3, -0.2, 4.0])
_xi7 = np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5, 0.4])
_S = np.asarray(jf.sim3.exp(_xi7))
_dist = np.array([0.1, -0.05, 0.001, 0.002, 0.01])

# Arguments (positional, keyword) of each wrapped function; float64 NumPy arrays, options as
# Python values. The first array argument is the one the vmap and grad tests vary.
ARGS: dict[str, tuple[tuple, dict]] = {
    "jf.apply": ((_T, _p), {}),
    "jf.apply_direction": ((_T, _p), {}),
    "jf.compose": ((_T, _T2), {}),
    "jf.frame": ((_p, _R), {}),
    "jf.from_rotation_translation": ((_R, _p), {}),
    "jf.identity": (((2,),), {"dtype": np.float64}),
    "jf.invert": ((_T,), {}),
    "jf.invert_rigid": ((_T,), {}),
    "jf.is_rigid": ((_T,), {"atol": 1e-6}),
    "jf.orthonormalize": ((_T,), {}),
    "jf.relative": ((_T, _T2), {}),
    "jf.rotation": ((_T,), {}),
    "jf.to_local": ((_T, _p), {}),
    "jf.translation": ((_T,), {}),
    "jf.from_homogeneous": ((np.array([1.0, 2.0, 3.0, 2.0]),), {}),
    "jf.to_homogeneous": ((_p,), {}),
    "so3.from_euler": ((np.array([0.1, 0.2, 0.3]), "xyz"), {}),
    "so3.to_euler": ((_R,), {"seq": "ZYX"}),
    "so3.to_quaternion": ((_R,), {}),
    "so3.to_quaternion_xyzw": ((_R,), {}),
    "so3.from_quaternion": ((_q,), {}),
    "so3.from_quaternion_xyzw": ((_q,), {}),
    "so3.angle_between": ((_R, _R2), {}),
    "so3.exp": ((np.array([0.3, -0.2, 0.5]),), {}),
    "so3.from_6d": ((np.array([1.0, 0.1, 0.2, -0.1, 1.0, 0.3]),), {}),
    "so3.hat": ((_p,), {}),
    "so3.left_jacobian": ((_p,), {}),
    "so3.left_jacobian_inverse": ((np.array([0.3, -0.2, 0.5]),), {}),
    "so3.log": ((_R,), {}),
    "so3.local": ((_R, _R2), {}),
    "so3.retract": ((_R, np.array([0.3, -0.2, 0.5])), {}),
    "so3.median": ((np.stack([_R, _R2, _R]), np.array([1.0, 2.0, 1.0])), {"iterations": 3}),
    "so3.mean": (
        (np.stack([_R, _R2]), np.array([1.0, 2.0])),
        {"method": "geodesic", "iterations": 3},
    ),
    "so3.project": ((_R + 0.01,), {}),
    "so3.right_jacobian": ((_p,), {}),
    "so3.right_jacobian_inverse": ((np.array([0.3, -0.2, 0.5]),), {}),
    "so3.slerp": ((_R, _R2, np.array(0.3)), {}),
    "so3.to_6d": ((_R,), {}),
    "so3.vee": ((_R - _R.T,), {}),
    "se3.adjoint": ((_T,), {}),
    "se3.exp": ((np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5]),), {}),
    "se3.hat": ((np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5]),), {}),
    "se3.interpolate": ((_T, _T2, np.array(0.3)), {}),
    "se3.left_jacobian": ((np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5]),), {}),
    "se3.left_jacobian_inverse": ((np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5]),), {}),
    "se3.local": ((_T, _T2), {}),
    "se3.log": ((_T,), {}),
    "se3.mean": (
        (np.stack([_T, _T2]), np.array([1.0, 2.0])),
        {"method": "geodesic", "iterations": 3},
    ),
    "se3.retract": ((_T, np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5])), {}),
    "se3.right_jacobian": ((np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5]),), {}),
    "se3.right_jacobian_inverse": ((np.array([0.5, -1.0, 2.0, 0.3, -0.2, 0.5]),), {}),
    "se3.vee": ((np.asarray(jf.se3.hat(np.arange(6.0))),), {}),
    "sim3.adjoint": ((_S,), {}),
    "sim3.exp": ((_xi7,), {}),
    "sim3.from_scale_rotation_translation": ((np.array(2.0), _R, _p), {}),
    "sim3.hat": ((_xi7,), {}),
    "sim3.interpolate": ((_S, np.eye(4), np.array(0.3)), {}),
    "sim3.invert": ((_S,), {}),
    "sim3.left_jacobian": ((_xi7,), {}),
    "sim3.local": ((_S, _T), {}),
    "sim3.log": ((_S,), {}),
    "sim3.retract": ((_S, _xi7), {}),
    "sim3.right_jacobian": ((_xi7,), {}),
    "sim3.rotation": ((_S,), {}),
    "sim3.scale": ((_S,), {}),
    "sim3.vee": ((np.asarray(jf.sim3.hat(_xi7)),), {}),
    "uncertain.compose": ((_T, 0.01 * np.eye(6), _T2, 0.02 * np.eye(6)), {"order": 4}),
    "uncertain.fuse": (
        (np.stack([_T, _T2]), np.stack([0.01 * np.eye(6)] * 2)),
        {"iterations": 3},
    ),
    "uncertain.invert": ((_T, 0.01 * np.eye(6)), {}),
    "uncertain.mahalanobis": ((_T, 0.01 * np.eye(6), _T2), {"squared": True}),
    "uncertain.relative": ((_T, 0.01 * np.eye(6), _T2, 0.02 * np.eye(6)), {"order": 4}),
    "uncertain.sample": ((jax.random.key(0), _T, 0.01 * np.eye(6)), {"shape": (2,)}),
    "camera.equirectangular_project": ((np.array([2048.0, 1024.0]), _p), {}),
    "camera.equirectangular_unproject": ((np.array([2048.0, 1024.0]), np.array([10.0, 20.0])), {}),
    "so2.exp": ((np.array([0.7]),), {}),
    "so2.from_angle": ((np.array(0.7),), {}),
    "so2.hat": ((np.array([0.7]),), {}),
    "so2.interpolate": ((_R2d, _R2d.T, np.array(0.3)), {}),
    "so2.local": ((_R2d, _R2d.T), {}),
    "so2.log": ((_R2d,), {}),
    "so2.retract": ((_R2d, np.array([0.2])), {}),
    "so2.to_angle": ((_R2d,), {}),
    "so2.vee": ((_R2d - _R2d.T,), {}),
    "se2.adjoint": ((_T2d,), {}),
    "se2.exp": ((np.array([0.5, -1.0, 0.7]),), {}),
    "se2.hat": ((np.array([0.5, -1.0, 0.7]),), {}),
    "se2.interpolate": ((_T2d, np.eye(3), np.array(0.3)), {}),
    "se2.invert": ((_T2d,), {}),
    "se2.local": ((_T2d, np.eye(3)), {}),
    "se2.log": ((_T2d,), {}),
    "se2.retract": ((_T2d, np.array([0.5, -1.0, 0.7])), {}),
    "se2.left_jacobian": ((np.array([0.5, -1.0, 0.7]),), {}),
    "se2.left_jacobian_inverse": ((np.array([0.5, -1.0, 0.7]),), {}),
    "se2.right_jacobian": ((np.array([0.5, -1.0, 0.7]),), {}),
    "se2.right_jacobian_inverse": ((np.array([0.5, -1.0, 0.7]),), {}),
    "se2.vee": ((np.array([[0.0, -0.7, 0.5], [0.7, 0.0, -1.0], [0.0, 0.0, 0.0]]),), {}),
    "quaternion.canonicalize": ((-_q,), {}),
    "quaternion.conjugate": ((_q,), {}),
    "quaternion.from_matrix": ((_R,), {}),
    "quaternion.from_xyzw": ((_q,), {}),
    "quaternion.multiply": ((_q, _q2), {}),
    "quaternion.normalize": ((2 * _q,), {}),
    "quaternion.power": ((_q, np.array(0.3)), {}),
    "quaternion.rotate": ((_q, _p), {}),
    "quaternion.slerp": ((_q, _q2, np.array(0.3)), {}),
    "quaternion.to_matrix": ((_q,), {}),
    "quaternion.from_rotvec": ((np.array([0.3, -0.2, 0.5]),), {}),
    "quaternion.to_rotvec": ((_q,), {}),
    "quaternion.to_xyzw": ((_q,), {}),
    "camera.distort": ((np.array([0.1, -0.2]), _dist), {}),
    "camera.in_front": ((_p,), {}),
    "camera.intrinsics": ((np.array(500.0), np.array(480.0), np.array(320.0), np.array(240.0)), {}),
    "camera.look_at": ((_p, np.zeros(3), np.array([0.0, -1.0, 0.0])), {"convention": "opengl"}),
    "camera.opencv_to_opengl": ((_T,), {}),
    "camera.opengl_to_opencv": ((_T,), {}),
    "camera.project": ((_K, _p), {"distortion": _dist}),
    "camera.reprojection_residuals": ((_K, _T, _p[None], np.array([[300.0, 200.0]])), {}),
    "camera.undistort": ((np.array([0.1, -0.2]), _dist), {"iterations": 5}),
    "camera.unproject": ((_K, np.array([300.0, 200.0]), np.array(2.0)), {}),
    "optim.tangent_gradient": ((_T, _T2), {}),
    "pose.align": ((_pose_points, _pose_points @ _R.T + 0.5), {"with_scale": True}),
    "pose.p3p": ((_pose_points.reshape(2, 3, 3), _pose_cam.reshape(2, 3, 3)), {}),
    "pose.pnp": ((_K, _pose_points, _pose_pixels), {"distortion_model": "opencv"}),
}

NAMES = sorted(WRAPPED)


def _plain(name):
    return WRAPPED[name].__wrapped__


def _static_names(name) -> frozenset[str]:
    """The arguments `ARGS` passes as Python options (strings, ints, dtypes, shapes)."""
    args, kwargs = ARGS[name]
    params = list(inspect.signature(_plain(name)).parameters)
    static = {params[i] for i, a in enumerate(args) if not isinstance(a, np.ndarray)}
    return frozenset(static | {k for k, v in kwargs.items() if not isinstance(v, np.ndarray)})


def _assert_tree_close(actual, expected):
    chex.assert_trees_all_close(actual, expected, rtol=1e-12, atol=1e-12)
    chex.assert_trees_all_equal_dtypes(actual, expected)


def test_every_wrapped_function_has_arguments():
    assert set(ARGS) == set(WRAPPED)


def test_wrapping_keeps_name_docstring_and_signature():
    for name, fn in WRAPPED.items():
        plain = _plain(name)
        assert fn.__name__ == plain.__name__ and fn.__doc__ == plain.__doc__, name
        assert inspect.signature(fn) == inspect.signature(plain), name


class PublicVariantsTest(chex.TestCase):
    """Each wrapped function, called directly and inside the caller's jit, equals its plain
    function called on the same arguments."""

    @chex.variants(with_jit=True, without_jit=True)
    @parameterized.parameters(*NAMES)
    def test_matches_plain_function(self, name):
        args, kwargs = ARGS[name]
        static = _static_names(name)
        params = list(inspect.signature(_plain(name)).parameters)
        # The variant sees the arrays as arguments and the options bound.
        array_args = [(params[i], a) for i, a in enumerate(args) if params[i] not in static]
        options = {params[i]: a for i, a in enumerate(args) if params[i] in static}
        options |= {k: v for k, v in kwargs.items() if k in static}
        arrays = dict(array_args) | {k: v for k, v in kwargs.items() if k not in static}
        fn = WRAPPED[name]

        def call(*values):
            return fn(**dict(zip(arrays, values)), **options)

        _assert_tree_close(self.variant(call)(*arrays.values()), _plain_result(name))


@functools.cache
def _plain_result(name):
    """The plain function's result on `ARGS` (computed op by op, once per test session)."""
    args, kwargs = ARGS[name]
    return _plain(name)(*args, **kwargs)


@pytest.mark.parametrize("name", NAMES)
def test_lists_and_jax_arrays_accepted(name):
    """Nested lists and jax arrays give what the plain function gives on the NumPy arrays."""
    args, kwargs = ARGS[name]
    fn = WRAPPED[name]
    as_lists = [a.tolist() if isinstance(a, np.ndarray) else a for a in args]
    _assert_tree_close(fn(*as_lists, **kwargs), _plain_result(name))
    as_jax = [jnp.asarray(a) if isinstance(a, np.ndarray) else a for a in args]
    _assert_tree_close(fn(*as_jax, **kwargs), _plain_result(name))


def _first_array(name) -> int | None:
    args, _ = ARGS[name]
    return next((i for i, a in enumerate(args) if isinstance(a, np.ndarray)), None)


def _outcome(fn, args, kwargs):
    try:
        fn(*args, **kwargs)
    except Exception as err:  # the type and message are what is compared
        return type(err), str(err)
    return None


@pytest.mark.parametrize("name", NAMES)
def test_errors_are_the_plain_function_errors(name):
    """A wrongly shaped, a boolean and a complex first array raise what the plain function
    raises, type and message."""
    args, kwargs = ARGS[name]
    i = _first_array(name)
    if i is None:  # identity: a bad dtype option
        bad = [((), {"dtype": np.int32}), (("a",), {})]
        for b_args, b_kwargs in bad:
            expected = _outcome(_plain(name), b_args, b_kwargs)
            assert expected is not None
            assert _outcome(WRAPPED[name], b_args, b_kwargs) == expected
        return
    raised = 0
    for bad in (np.ones((7,)), np.ones(args[i].shape, bool), np.ones(args[i].shape, complex)):
        bad_args = list(args)
        bad_args[i] = bad
        expected = _outcome(_plain(name), bad_args, kwargs)
        raised += expected is not None
        for value in (bad, jnp.asarray(bad)):
            bad_args[i] = value
            assert _outcome(WRAPPED[name], bad_args, kwargs) == expected, (name, bad.dtype)
    assert raised >= 2, name


def test_static_option_errors_are_the_plain_function_errors():
    for name, args, kwargs in [
        ("so3.from_euler", (np.zeros(3), "xyq"), {}),
        ("so3.to_euler", (_R, "xyZ"), {}),
        ("camera.look_at", (_p, np.zeros(3), np.array([0.0, 1.0, 0.0])), {"convention": "gl"}),
    ]:
        expected = _outcome(_plain(name), args, kwargs)
        assert expected is not None and expected[0] is ValueError, name
        assert _outcome(WRAPPED[name], args, kwargs) == expected, name


def _differentiable(name):
    if _first_array(name) is None:
        return False
    args, kwargs = ARGS[name]
    arrays = [i for i, a in enumerate(args) if isinstance(a, np.ndarray)]

    def call(*values):
        call_args = list(args)
        for i, v in zip(arrays, values):
            call_args[i] = v
        return _plain(name)(*call_args, **kwargs)

    out = jax.eval_shape(call, *[args[i] for i in arrays])
    leaves = jax.tree_util.tree_leaves(out)
    return _first_array(name) is not None and all(
        jnp.issubdtype(x.dtype, jnp.floating) for x in leaves
    )


@pytest.mark.parametrize("name", [n for n in NAMES if _differentiable(n)])
def test_vmap_and_grad_trace_the_plain_function(name):
    """Inside the caller's transformations the wrapper adds nothing: the traced programs
    (jaxprs) of vmap and grad are those of the plain function (jit: `PublicVariantsTest`)."""
    args, kwargs = ARGS[name]
    i = _first_array(name)

    def loss(fn, x):
        call_args = list(args)
        call_args[i] = x
        leaves = jax.tree_util.tree_leaves(fn(*call_args, **kwargs))
        return sum(jnp.sum(jnp.sin(leaf)) for leaf in leaves)

    x = jnp.asarray(args[i])
    batch = jnp.stack([x, 1.001 * x])
    for transform, value in ((jax.grad, x), (jax.vmap, batch)):
        programs = [
            str(jax.make_jaxpr(transform(functools.partial(loss, fn)))(value))
            for fn in (WRAPPED[name], _plain(name))
        ]
        assert programs[0] == programs[1], name


def test_a_plain_call_dispatches_one_compiled_program():
    """The wrapper calls `jax.jit(fn)`: a second call of a shape does not trace again."""
    traces = []

    def fn(x):
        traces.append(1)
        return x + 1

    wrapped = _jit.public(fn)
    x = jnp.ones(3)
    wrapped(x)
    wrapped(x)
    assert len(traces) == 1
    # Inside a trace and under checked, the plain function runs (traced each time here).
    jax.jit(wrapped)(x)
    jf.checked(wrapped)(x)
    assert len(traces) == 3


@pytest.mark.parametrize("first_plain", [False, True])
def test_checked_checks_before_and_after_a_plain_call(first_plain):
    singular = jnp.zeros((4, 4))
    if first_plain:
        jf.invert(singular)  # compiles and caches the unchecked program for this shape
    err, _ = jf.checked(jf.invert)(singular)
    assert err.get() is not None and "singular" in err.get()
    err, _ = jax.jit(jf.checked(jf.invert))(singular)
    assert err.get() is not None and "singular" in err.get()
    if not first_plain:
        jf.invert(singular)
        err, _ = jf.checked(jf.invert)(singular)
        assert err.get() is not None and "singular" in err.get()


def test_public_rejects_unknown_static_names():
    with pytest.raises(ValueError, match="no arguments"):
        _jit.public(lambda x: x, static_argnames=("y",))

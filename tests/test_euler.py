"""Tests of `from_euler` / `to_euler` against SciPy's `Rotation`, at and near gimbal lock.

SciPy is the reference for every one of the 24 sequences (12 axis sequences, extrinsic and
intrinsic). Angle comparisons are modulo 2 pi, since +-pi are the same angle.

Speed: the functions run eagerly, where JAX compiles each primitive once per shape and dtype
and then reuses it for every sequence. Almost every test therefore uses batches of the one size
`N` (jit would compile once per sequence instead, several times slower here).
"""

import itertools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxframes._euler import from_euler, to_euler

TAIT_BRYAN = ["".join(p) for p in itertools.permutations("xyz")]
PROPER = [a + b + a for a in "xyz" for b in "xyz" if a != b]
SEQUENCES = [s for base in TAIT_BRYAN + PROPER for s in (base, base.upper())]
DTYPES = [np.float64, np.float32]
N = 2048  # the batch size of (almost) every test
# Round-trip tolerance on matrix entries, per dtype.
MATRIX_ATOL = {np.float64: 1e-12, np.float32: 2e-6}


def _is_proper(seq: str) -> bool:
    return seq[0].lower() == seq[2].lower()


def _singular_middles(seq: str) -> list[float]:
    """The second angles at which `seq` is in gimbal lock."""
    return [0.0, math.pi] if _is_proper(seq) else [math.pi / 2, -math.pi / 2]


def _distance_to_lock(seq: str, second: np.ndarray) -> np.ndarray:
    """How far a second angle is from gimbal lock, in radians."""
    if _is_proper(seq):
        second = np.abs(second)
        return np.minimum(second, np.pi - second)
    return np.pi / 2 - np.abs(second)


def _angle_error(a, b) -> np.ndarray:
    """|a - b| modulo 2 pi, in float64."""
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    return np.abs((d + np.pi) % (2 * np.pi) - np.pi)


def _scipy_as_euler(R: np.ndarray, seq: str) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        return Rotation.from_matrix(np.asarray(R, np.float64)).as_euler(seq)


def _random_angles(seed: int, low: float = -2 * np.pi, high: float = 2 * np.pi) -> np.ndarray:
    return np.random.default_rng(seed).uniform(low, high, (N, 3))


def _random_rotations(seed: int) -> np.ndarray:
    return Rotation.random(N, rng=np.random.default_rng(seed)).as_matrix()


def _octahedral_group() -> np.ndarray:
    """The 24 rotations that permute the coordinate axes: exact zeros at gimbal lock."""
    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product([1.0, -1.0], repeat=3):
            M = np.zeros((3, 3))
            M[range(3), perm] = signs
            if np.linalg.det(M) > 0:
                mats.append(M)
    return np.stack(mats)


def _locked_angles(seq: str, seed: int) -> np.ndarray:
    """N angle triples whose second angle is exactly singular, half at each singular value."""
    angles = _random_angles(seed, -np.pi, np.pi)
    angles[:, 1] = np.repeat(_singular_middles(seq), N // 2)
    return angles


def _elementary(axis: str, t: float, cos_sin: tuple[float, float] | None = None) -> np.ndarray:
    """The rotation by `t` about `axis`, or the one with the given cosine and sine."""
    c, s = cos_sin or (math.cos(t), math.sin(t))
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


# ----------------------------------------------------------------------------- from_euler


def test_from_euler_known_answers():
    angles = [0.3, -1.2, 2.5]
    Rx, Ry, Rz = (_elementary(a, t) for a, t in zip("xyz", angles, strict=True))
    np.testing.assert_allclose(from_euler(angles, "xyz"), Rz @ Ry @ Rx, rtol=0, atol=1e-15)
    np.testing.assert_allclose(from_euler(angles, "XYZ"), Rx @ Ry @ Rz, rtol=0, atol=1e-15)
    quarter_z = from_euler(jnp.array([0.0, 0.0, jnp.pi / 2]), "xyz")
    np.testing.assert_allclose(quarter_z, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], rtol=0, atol=1e-16)


@pytest.mark.parametrize("seq", SEQUENCES)
def test_from_euler_matches_scipy(seq):
    angles = _random_angles(seed=0)
    R = from_euler(angles, seq)
    assert R.dtype == jnp.float64 and R.shape == (N, 3, 3)
    np.testing.assert_allclose(R, Rotation.from_euler(seq, angles).as_matrix(), rtol=0, atol=1e-12)

    # float32 against the float64 reference of the same (float32) angles.
    angles32 = angles.astype(np.float32)
    R32 = from_euler(angles32, seq)
    assert R32.dtype == jnp.float32
    expected = Rotation.from_euler(seq, angles32.astype(np.float64)).as_matrix()
    np.testing.assert_allclose(R32, expected, rtol=0, atol=2e-6)


@pytest.mark.parametrize("base", TAIT_BRYAN + PROPER)
def test_intrinsic_is_reversed_extrinsic(base):
    angles = _random_angles(seed=1)
    np.testing.assert_allclose(
        from_euler(angles, base.upper()), from_euler(angles[:, ::-1], base[::-1]), atol=1e-15
    )


# ------------------------------------------------------------------------------- to_euler


@pytest.mark.parametrize("seq", SEQUENCES)
def test_to_euler_matches_scipy(seq):
    R = _random_rotations(seed=2)
    angles = to_euler(R, seq)
    assert angles.dtype == jnp.float64 and angles.shape == (N, 3)
    assert _angle_error(angles, _scipy_as_euler(R, seq)).max() <= 1e-10
    # The ranges SciPy documents.
    a = np.asarray(angles)
    assert np.all(np.abs(a) <= np.pi)
    if _is_proper(seq):
        assert np.all(a[:, 1] >= 0)
    else:
        assert np.all(np.abs(a[:, 1]) <= np.pi / 2)


@pytest.mark.parametrize("seq", SEQUENCES)
def test_to_euler_float32_matches_scipy(seq):
    # The Euler angles' condition number grows like 1 / sin(distance to gimbal lock).
    R = _random_rotations(seed=3)
    expected = _scipy_as_euler(R, seq)
    angles = to_euler(R.astype(np.float32), seq)
    assert angles.dtype == jnp.float32
    error = _angle_error(angles, expected).max(axis=1)
    assert np.all(error * np.sin(_distance_to_lock(seq, expected[:, 1])) <= 2e-6)


@pytest.mark.parametrize("seq", SEQUENCES)
def test_angles_round_trip(seq):
    # Inside the documented ranges and away from gimbal lock the angles are unique.
    angles = _random_angles(seed=4, low=-3.1, high=3.1)
    angles[:, 1] = np.random.default_rng(5).uniform(0.01, np.pi - 0.01, N)
    if not _is_proper(seq):
        angles[:, 1] -= np.pi / 2
    np.testing.assert_allclose(to_euler(from_euler(angles, seq), seq), angles, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("seq", SEQUENCES)
def test_matrix_round_trip(seq, dtype):
    R = _random_rotations(seed=6).astype(dtype)
    R_again = from_euler(to_euler(R, seq), seq)
    assert R_again.dtype == dtype
    np.testing.assert_allclose(R_again, R, rtol=0, atol=MATRIX_ATOL[dtype])


# ---------------------------------------------------------------------------- gimbal lock


@pytest.mark.parametrize("seq", SEQUENCES)
def test_gimbal_lock_matches_scipy(seq):
    R = Rotation.from_euler(seq, _locked_angles(seq, seed=7)).as_matrix()
    angles = np.asarray(to_euler(R, seq))
    assert _angle_error(angles, _scipy_as_euler(R, seq)).max() <= 1e-10
    assert np.all(angles[:, 2] == 0), "at gimbal lock the third angle is set to zero"
    np.testing.assert_allclose(from_euler(angles, seq), R, rtol=0, atol=1e-12)

    R32 = R.astype(np.float32)
    angles32 = to_euler(R32, seq)
    assert angles32.dtype == jnp.float32
    assert np.all(np.asarray(angles32)[:, 2] == 0)
    np.testing.assert_allclose(from_euler(angles32, seq), R32, rtol=0, atol=2e-6)


@pytest.mark.parametrize("seq", SEQUENCES)
def test_exact_axis_permutations(seq):
    # Shepperd's quaternion of these is exact, so (a, b) or (c, d) is exactly zero at lock.
    R = np.tile(_octahedral_group(), (N // 24 + 1, 1, 1))[:N]
    expected = _scipy_as_euler(R, seq)
    for dtype in DTYPES:
        angles = to_euler(R.astype(dtype), seq)
        assert _angle_error(angles, expected).max() <= (1e-15 if dtype == np.float64 else 1e-6)
        np.testing.assert_allclose(from_euler(angles, seq), R, rtol=0, atol=MATRIX_ATOL[dtype])


@pytest.mark.parametrize("seq", ["xyz", "ZXY", "zxz", "YZY"])
def test_between_thresholds_is_more_exact_than_scipy(seq):
    # Second angle 1e-9 from lock: SciPy (threshold 1e-7) zeroes the third angle and moves the
    # rotation by ~1e-9; jaxframes (threshold 10 eps) keeps the exact decomposition.
    angles = _random_angles(seed=8, low=-np.pi, high=np.pi)
    angles[:, 1] = _singular_middles(seq)[0] + 1e-9
    R = Rotation.from_euler(seq, angles).as_matrix()
    ours_error = np.abs(np.asarray(from_euler(to_euler(R, seq), seq)) - R).max()
    scipy_error = np.abs(Rotation.from_euler(seq, _scipy_as_euler(R, seq)).as_matrix() - R).max()
    assert ours_error <= 1e-14
    assert scipy_error >= 1e-10


_NEAR_LOCK_OFFSETS = np.array([0.0, 1e-12, 1e-8, 1e-6, 1e-4, 1e-2])


@pytest.mark.parametrize("seq", SEQUENCES)
def test_near_gimbal_lock(seq):
    # Second angles at and near each singular value, from both sides.
    rng = np.random.default_rng(17)
    angles = _random_angles(seed=18, low=-np.pi, high=np.pi)
    middles = rng.choice(_singular_middles(seq), N)
    offsets = rng.choice(_NEAR_LOCK_OFFSETS, N) * rng.choice([-1.0, 1.0], N)
    angles[:, 1] = middles + offsets
    R = Rotation.from_euler(seq, angles).as_matrix()
    # Where both are regular (and well conditioned) the angles agree with SciPy's.
    far = np.abs(offsets) >= 1e-4
    angles64 = to_euler(R, seq)
    assert _angle_error(angles64[far], _scipy_as_euler(R[far], seq)).max() <= 1e-10
    # Within 10 eps of lock the third angle is zeroed, which moves the rotation by up to twice
    # the distance to lock: 2.4e-6 in float32 (plus rounding), 4.4e-15 in float64.
    for dtype, atol in [(np.float64, 1e-12), (np.float32, 4e-6)]:
        R_dtype = R.astype(dtype)
        R_again = from_euler(to_euler(R_dtype, seq), seq)
        np.testing.assert_allclose(R_again, R_dtype, rtol=0, atol=atol)


# ------------------------------------------------------------------------------ gradients
# Each output depends on its own batch element only, so the gradient of a sum over the batch
# holds every element's gradient, and a JVP with a tangent per element gives each element's
# directional derivative. Both avoid vmap, whose op-by-op cost dominates eager tests.


def _barely_off_lock(seq: str, n: int, seed: int, tiny: float) -> np.ndarray:
    """n matrices `tiny` from lock: the quaternion's (c, d) is ~tiny (proper sequences).

    Built from elementary rotations with the middle one's cosine and sine given exactly, since
    1e-170 from pi/2 is not representable as an angle. (For Tait-Bryan sequences c and d are
    sums of O(1) quaternion components, never that small; the matrices are then just locked.)
    """
    cos_sin = (1.0, tiny) if _is_proper(seq) else (tiny, 1.0)
    angles = np.random.default_rng(seed).uniform(-np.pi, np.pi, (n, 3))
    out = []
    for a in angles:
        factors = [_elementary(axis, t) for axis, t in zip(seq.lower(), a, strict=True)]
        factors[1] = _elementary(seq[1].lower(), 0.0, cos_sin)
        if seq.islower():
            factors = factors[::-1]
        out.append(factors[0] @ factors[1] @ factors[2])
    return np.stack(out)


def _gradient_points(seq: str, dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matrices, angles and cotangent weights, (N, 3, 3), (N, 3), (N, 3), in `dtype`.

    Matrices: exact zeros (the axis permutations), matrices so close to lock that the squares
    of the quaternion's small components underflow (where `jnp.hypot`'s gradient is NaN) and
    SciPy's singular matrices in the first half, random rotations in the second. Angles:
    exactly at lock, all zero, then random.
    """
    tiny = 1e-170 if dtype == np.float64 else 1e-25
    half = N // 2
    locked = Rotation.from_euler(seq, _locked_angles(seq, seed=9)).as_matrix()
    R = np.concatenate(
        [
            _octahedral_group(),
            _barely_off_lock(seq, 40, seed=15, tiny=tiny),
            locked[64:half],
            _random_rotations(seed=10)[half:],
        ]
    )
    angles = _locked_angles(seq, seed=11)
    angles[N // 4 : half] = 0.0
    angles[half:] = _random_angles(seed=12)[half:]
    w = np.random.default_rng(13).normal(size=(N, 3))
    return R, angles, w


def _loss(R, angles, w, seq):
    """A scalar function of to_euler and one of from_euler (batch elements are independent)."""
    return jnp.sum(to_euler(R, seq) * w) + jnp.sum(from_euler(angles, seq) * w[..., None])


# float64: one sequence per case (extrinsic / intrinsic, Tait-Bryan / proper, both permutation
# signs); float32: an intrinsic Tait-Bryan and an extrinsic proper one. The NaN-safe branches
# are the same code for every sequence, and each jitted gradient costs a compilation (eager
# would compile every primitive of the backward pass once per dtype, slower still).
@pytest.mark.parametrize(
    "seq, dtype",
    [(seq, np.float64) for seq in ["xyz", "XYZ", "zyz", "ZXZ"]]
    + [(seq, np.float32) for seq in ["XYZ", "zyz"]],
)
def test_gradients_finite_at_gimbal_lock_and_correct_elsewhere(seq, dtype):
    R, angles, w = (x.astype(dtype) for x in _gradient_points(seq, dtype))
    grad = jax.jit(jax.grad(_loss, argnums=(0, 1)), static_argnums=3)
    grad_R, grad_angles = grad(R, angles, w, seq)
    assert grad_R.dtype == dtype and grad_angles.dtype == dtype
    assert bool(jnp.all(jnp.isfinite(grad_R))) and bool(jnp.all(jnp.isfinite(grad_angles)))
    if dtype == np.float32:
        return

    # Away from lock the reverse-mode gradient is right: paired with a direction V, each
    # matrix's gradient matches the central difference of its weighted angles along V. Any
    # direction works: to_euler is defined, and smooth, off SO(3) too.
    regular = _distance_to_lock(seq, _scipy_as_euler(R, seq)[:, 1]) > 0.1
    regular[: N // 2] = False
    V = np.random.default_rng(14).normal(size=(N, 3, 3))
    h = 1e-6
    plus, minus = np.asarray(to_euler(R + h * V, seq)), np.asarray(to_euler(R - h * V, seq))
    central = np.sum((plus - minus) * w, axis=-1) / (2 * h)
    directional = np.sum(np.asarray(grad_R) * V, axis=(-2, -1))
    np.testing.assert_allclose(directional[regular], central[regular], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("seq", SEQUENCES)
def test_from_euler_jacobian_matches_finite_differences(seq):
    angles = _random_angles(seed=15, low=-np.pi, high=np.pi)
    direction = np.random.default_rng(16).normal(size=(N, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    _, derivative = jax.jvp(lambda a: from_euler(a, seq), (angles,), (direction,))
    h = 1e-5
    plus = np.asarray(from_euler(angles + h * direction, seq))
    minus = np.asarray(from_euler(angles - h * direction, seq))
    np.testing.assert_allclose(derivative, (plus - minus) / (2 * h), rtol=1e-6, atol=1e-9)


# ---------------------------------------------------------------- batching, jit and vmap


def test_broadcasting_jit_vmap():
    seq = "ZXZ"
    angles = np.random.default_rng(16).uniform(-np.pi, np.pi, (3, 1, 2, 3))
    R = from_euler(angles, seq)
    assert R.shape == (3, 1, 2, 3, 3)
    expected = Rotation.from_euler(seq, angles.reshape(-1, 3)).as_matrix().reshape(R.shape)
    np.testing.assert_allclose(R, expected, rtol=0, atol=1e-12)
    back = to_euler(R, seq)
    assert back.shape == (3, 1, 2, 3)
    expected_back = _scipy_as_euler(np.asarray(R).reshape(-1, 3, 3), seq).reshape(back.shape)
    assert _angle_error(back, expected_back).max() <= 1e-10

    # jit fuses the element-wise code, which may change the last bit on XLA CPU: a few ulp.
    ulp = 4 * np.finfo(np.float64).eps
    np.testing.assert_allclose(jax.jit(from_euler, static_argnums=1)(angles, seq), R, atol=ulp)
    np.testing.assert_allclose(jax.jit(to_euler, static_argnums=1)(R, seq), back, atol=ulp)
    vmapped_from = jax.vmap(lambda a: from_euler(a, seq))(angles)
    # (Under jit: eager vmap of to_euler would compile every batched primitive anew.)
    vmapped_to = jax.jit(jax.vmap(lambda m: to_euler(m, seq)))(R)
    np.testing.assert_allclose(vmapped_from, R, rtol=0, atol=ulp)
    np.testing.assert_allclose(vmapped_to, back, rtol=0, atol=ulp)


_OFFSETS = [0.0, 1e-12, 1e-8, 1e-4, 0.3, 1.0]


@st.composite
def _cases(draw):
    seq = draw(st.sampled_from(SEQUENCES))
    batch = draw(st.sampled_from([(), (1,), (3, 1, 2)]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    angles = rng.uniform(-4.0, 4.0, batch + (3,))
    if draw(st.sampled_from(["uniform", "near_lock"])) == "near_lock":
        middle = draw(st.sampled_from(_singular_middles(seq)))
        offset = draw(st.sampled_from(_OFFSETS)) * draw(st.sampled_from([1.0, -1.0]))
        angles[..., 1] = middle + offset
    return seq, angles


# float64 only: every new shape and dtype costs eager compilations, and float32 at and near
# gimbal lock is covered by the batched tests above.
@settings(max_examples=25, deadline=None)
@given(_cases())
def test_property_round_trip(case):
    seq, angles = case
    atol = MATRIX_ATOL[np.float64]
    R = from_euler(angles, seq)
    assert R.shape == angles.shape + (3,) and R.dtype == angles.dtype
    expected = Rotation.from_euler(seq, angles.reshape(-1, 3).astype(np.float64)).as_matrix()
    np.testing.assert_allclose(np.asarray(R).reshape(-1, 3, 3), expected, rtol=0, atol=atol)
    back = to_euler(R, seq)
    assert back.shape == angles.shape and back.dtype == angles.dtype
    np.testing.assert_allclose(from_euler(back, seq), R, rtol=0, atol=atol)


# ------------------------------------------------------------------------ dtypes, errors


def test_dtypes():
    angles32 = _random_angles(seed=19).astype(np.float32)
    assert from_euler(angles32, "xyz").dtype == jnp.float32
    assert from_euler(jnp.asarray(angles32), "xyz").dtype == jnp.float32
    assert to_euler(from_euler(angles32, "xyz"), "XYZ").dtype == jnp.float32

    ints = np.random.default_rng(20).integers(-7, 7, (N, 3))
    R = from_euler(ints, "zyz")
    assert R.dtype == jnp.float64  # integers promote to JAX's default float (x64 is on)
    np.testing.assert_array_equal(R, from_euler(ints.astype(np.float64), "zyz"))
    assert from_euler([1, 2, 3], "xyz").dtype == jnp.float64
    eye = np.broadcast_to(np.eye(3, dtype=np.int32), (N, 3, 3))
    assert to_euler(eye, "xyz").dtype == jnp.float64


@pytest.mark.parametrize(
    "bad", [np.array([True, False, True]), np.array([1.0, 2.0, 3.0]) * 1j], ids=["bool", "complex"]
)
def test_bool_and_complex_raise_type_error(bad):
    with pytest.raises(TypeError, match="angles"):
        from_euler(bad, "xyz")
    with pytest.raises(TypeError, match="R"):
        to_euler(np.broadcast_to(bad, (3, 3)), "xyz")


def test_bad_shapes_raise_value_error():
    with pytest.raises(ValueError, match=r"angles.*\(4, 2\)"):
        from_euler(np.zeros((4, 2)), "xyz")
    with pytest.raises(ValueError, match=r"angles.*\(\)"):
        from_euler(1.0, "xyz")
    with pytest.raises(ValueError, match=r"R.*\(5, 3, 4\)"):
        to_euler(np.zeros((5, 3, 4)), "xyz")
    with pytest.raises(ValueError, match=r"R.*\(3,\)"):
        to_euler(np.zeros(3), "xyz")
    # At trace time, under jit too.
    with pytest.raises(ValueError, match=r"angles.*\(2,\)"):
        jax.jit(from_euler, static_argnums=1)(np.zeros(2), "xyz")


@pytest.mark.parametrize("seq", ["xxy", "xyy", "XYY", "xYz", "Xyz", "xy", "xyzx", "", "abc", "xy1"])
def test_bad_seq_raises_value_error(seq):
    for call in (lambda: from_euler(np.zeros(3), seq), lambda: to_euler(np.eye(3), seq)):
        with pytest.raises(ValueError, match="seq") as info:
            call()
        assert repr(seq) in str(info.value)


@pytest.mark.parametrize("seq", [None, 123, ("x", "y", "z"), b"xyz"])
def test_non_string_seq_raises_type_error(seq):
    with pytest.raises(TypeError, match="seq") as info:
        from_euler(np.zeros(3), seq)
    assert type(seq).__name__ in str(info.value)
    with pytest.raises(TypeError, match="seq"):
        to_euler(np.eye(3), seq)

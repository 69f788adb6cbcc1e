"""`_numerics.sincos` against mpmath (float64) and float64 NumPy (float32)."""

from decimal import Decimal, localcontext

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest

from jaxframes._numerics import _half_pi_parts, sincos

DTYPES = (np.float32, np.float64)
# |x| below which the range reduction is exact in k (see `sincos`).
EXACT_RANGE = {np.float32: 6434.0, np.float64: 1.6e6}


def _samples(dtype) -> np.ndarray:
    rng = np.random.default_rng(7)
    limit = EXACT_RANGE[dtype]
    x = np.concatenate(
        [
            rng.uniform(-10, 10, 4000),
            rng.uniform(-limit, limit, 4000),
            np.arange(-400, 401) * (np.pi / 4),  # the quadrant boundaries, and near zeros
            np.arange(-400, 401) * (np.pi / 4) + 1e-3,
            [0.0, -0.0, 1e-30, -1e-30, 1e-8],
        ]
    )
    return x.astype(dtype)


def _mp_sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with mpmath.workdps(40):
        s = np.array([float(mpmath.sin(mpmath.mpf(float(v)))) for v in x])
        c = np.array([float(mpmath.cos(mpmath.mpf(float(v)))) for v in x])
    return s, c


@pytest.mark.parametrize("dtype", DTYPES)
def test_half_pi_parts_sum_to_half_pi_and_multiply_exactly(dtype):
    parts = _half_pi_parts(dtype)
    assert all(np.asarray(p, dtype) == p for p in parts)  # representable in the dtype
    bits = 60 if dtype == np.float32 else 119
    with localcontext() as context:
        context.prec = 110
        total = sum(Decimal(p) for p in parts)
        with mpmath.workdps(110):
            half_pi = Decimal(mpmath.nstr(mpmath.pi / 2, 105))
        assert abs(total - half_pi) < Decimal(2) ** -bits
    # All but the last part times any |k| < 2**k_bits is exact in the dtype.
    k = np.arange(-(2**12 if dtype == np.float32 else 2**20) + 1, 2**12, 7, dtype=np.float64)
    for p in parts[:-1]:
        exact = k * p  # float64 holds the exact product (p has at most 33 bits, k 20)
        np.testing.assert_array_equal((k.astype(dtype) * dtype(p)).astype(np.float64), exact)


@pytest.mark.parametrize("dtype", DTYPES)
def test_sincos_matches_mpmath_within_the_exact_range(dtype):
    x = _samples(dtype)
    s, c = jax.jit(sincos)(jnp.asarray(x))
    ref_s, ref_c = _mp_sincos(x)
    eps = np.finfo(dtype).eps
    for got, ref in ((s, ref_s), (c, ref_c)):
        got = np.asarray(got, np.float64)
        assert got.dtype == np.float64 and np.all(np.abs(got) <= 1)
        np.testing.assert_array_less(np.abs(got - ref), eps)  # absolute: under 1 eps
        # relative to the exactly rounded result, zeros of sin and cos included
        ulp = np.spacing(np.abs(ref).astype(dtype)).astype(np.float64)
        assert np.max(np.abs(got - ref) / ulp) <= 3


@pytest.mark.parametrize("dtype", DTYPES)
def test_sincos_beyond_the_exact_range_stays_bounded_and_close(dtype):
    # Past the exact range the error grows like eps |x|, the rounding of x itself.
    eps = np.finfo(dtype).eps
    x = np.array([1e4, -3e4, 1e5, -3e5, 2.5e6, 1e7, 1e9], dtype)
    x = x[4 * eps * np.abs(x) < 0.5]  # where the bound below still says something
    s, c = sincos(jnp.asarray(x))
    ref_s, ref_c = _mp_sincos(x)
    np.testing.assert_array_less(np.abs(np.asarray(s, np.float64) - ref_s), 4 * eps * np.abs(x))
    np.testing.assert_array_less(np.abs(np.asarray(c, np.float64) - ref_c), 4 * eps * np.abs(x))
    huge = jnp.asarray([1e30, -3e37, 1e300 if dtype == np.float64 else 3e38], dtype)
    for out in sincos(huge):
        assert np.all(np.abs(np.asarray(out)) <= 1)
    for out in sincos(jnp.asarray([np.inf, -np.inf, np.nan], dtype)):
        assert np.all(np.isnan(np.asarray(out)))


@pytest.mark.parametrize("dtype", DTYPES)
def test_sincos_derivatives_are_cos_and_minus_sin(dtype):
    x = jnp.asarray(np.linspace(-20, 20, 401), dtype)
    d_sin = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    d_cos = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    dd_sin = jax.vmap(jax.grad(jax.grad(lambda v: sincos(v)[0])))(x)
    tol = 4 * np.finfo(dtype).eps
    np.testing.assert_allclose(d_sin, np.cos(np.asarray(x, np.float64)), rtol=0, atol=tol)
    np.testing.assert_allclose(d_cos, -np.sin(np.asarray(x, np.float64)), rtol=0, atol=tol)
    np.testing.assert_allclose(dd_sin, -np.sin(np.asarray(x, np.float64)), rtol=0, atol=tol)

"""Formulations that exist only because XLA's CPU backend runs them faster than the plain form.

Each function here computes what its plain `jnp` twin (named in its docstring) computes, bit
for bit or to rounding, and `tests/test_xla_cpu.py` compares the two, values and gradients, in
float32 and float64. The maths modules call these helpers by name, so that a reader sees "this
is the XLA CPU form of X" and can put the twin in its place to read or change the maths. Why
each one pays, with its measurements, is in `benchmarks/NOTES.md` under the topic named in its
docstring; the kernel-count test in `tests/test_xla_cpu.py` notices when a JAX upgrade undoes
the work for `pose.refine`.

What XLA CPU does that these work around:

* Its runtime runs a program's kernels on the calling thread while at most 8 are ready at a
  time and hands half of them to its thread pool beyond that, which costs a small program more
  than its kernels. Every reduction, every loop-carried array, every constant table (an
  identity matrix, a gather's indices) and every LAPACK call is a kernel of its own.
* A fused concatenate is one loop per operand, each of which rereads the fusion's inputs.
* Within one fusion it re-evaluates a shared subexpression for every output entry (or splits
  the fusion), so work per frame is best written to memory before the entries are formed.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
from jax.core import Tracer

from ._matrix import matvec
from ._numerics import horner

__all__ = [
    "CPU_COMPILER_OPTIONS",
    "FAST_COMPILE_OPTIONS",
    "FastCompileJit",
    "all_of",
    "add_to_diagonal",
    "cholesky_solve",
    "diagonal",
    "inverse_by_select",
    "inverse_power_of_two",
    "log_angle",
    "materialize",
    "packed_while_loop",
    "PackedLayout",
    "retract_rows",
    "rsqrt",
    "stack_by_select",
    "stack_then_divide",
    "sum_last_axis",
]

_State = TypeVar("_State")

#: XLA options under which `pose.refine` compiles when it is called outside a trace on CPU:
#: LLVM may reassociate floating-point sums (and contract products into fused multiply-adds),
#: so that it vectorises the sums over the points; NaN and infinity are honoured as always.
#: XLA CPU otherwise evaluates a floating-point reduction one element at a time
#: (benchmarks/NOTES.md, "refine"). Inside your own `jax.jit`, pass them there:
#: `jax.jit(f, compiler_options=jaxframes.pose.CPU_COMPILER_OPTIONS)` (they then apply to all
#: of `f`). Plain twin: no options (the same results to rounding).
CPU_COMPILER_OPTIONS = {
    "xla_cpu_enable_fast_math": True,
    "xla_cpu_fast_math_honor_nans": True,
    "xla_cpu_fast_math_honor_infs": True,
    "xla_cpu_fast_math_honor_division": True,
    "xla_cpu_fast_math_honor_functions": True,
}


#: XLA option under which `pose.ransac` compiles when called outside a trace (`lsq.solve` adds
#: one of its own): XLA CPU's loop emitters instead of its newer fusion emitters, which compile
#: it in about a fifth less time and run it as fast (benchmarks/NOTES.md,
#: "compile time"). Inside your own `jax.jit`, pass them there: `jax.jit(f,
#: compiler_options=jaxframes.pose.FAST_COMPILE_OPTIONS)`. Plain twin: no options.
FAST_COMPILE_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def _known_options(options: tuple[tuple[str, Any], ...]) -> dict[str, Any] | None:
    """`dict(options)` if this XLA knows them all (a release may drop one), else None; asked
    once per set of options, by compiling a trivial program."""
    try:
        jax.jit(jnp.negative, compiler_options=dict(options)).lower(1.0).compile()
    except jax.errors.JaxRuntimeError:
        return None
    return dict(options)


class FastCompileJit:
    """`jax.jit(fn, **jit_options)`, compiled under `options` (`FAST_COMPILE_OPTIONS` unless
    given) where XLA has them when called outside a trace (JAX takes compiler options on a
    top-level jit only; inside a caller's trace it is the plain jit, inlined). The options'
    jit is built at the first call or `lower`, so importing jaxframes starts no backend. Plain
    twin: `jax.jit(fn, **jit_options)`."""

    def __init__(self, fn: Callable, options: dict[str, Any] | None = None, **jit_options: Any):
        functools.update_wrapper(self, fn)
        self.fn, self.jit_options, self._jitted = fn, jit_options, None
        self.options = dict(FAST_COMPILE_OPTIONS if options is None else options)
        self._plain = jax.jit(fn, **jit_options)

    def _jit(self):
        if self._jitted is None:
            options = _known_options(tuple(sorted(self.options.items())))
            self._jitted = jax.jit(self.fn, compiler_options=options, **self.jit_options)
        return self._jitted

    def __call__(self, *args, **kwargs):
        leaves = jax.tree_util.tree_leaves((args, kwargs))
        if any(isinstance(x, Tracer) for x in leaves):
            return self._plain(*args, **kwargs)
        return self._jit()(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self._jit().lower(*args, **kwargs)


def stack_by_select(entries: Sequence[jax.Array]) -> jax.Array:
    """`jnp.stack(entries, axis=-1)` of arrays of one shape, as a chain of selects on the new
    axis' index (bit for bit).

    One vectorised loop that evaluates every entry at each position, where a fused
    concatenate is one loop per entry rereading the inputs; it pays where the inputs are large
    and the entries cheap to recompute (benchmarks/NOTES.md, "invert" and "quaternions").
    Plain twin: `jnp.stack(entries, axis=-1)`.
    """
    index = jax.lax.broadcasted_iota(jnp.int32, entries[0].shape + (len(entries),), entries[0].ndim)
    out = entries[-1][..., None]
    for k in range(len(entries) - 2, -1, -1):
        out = jnp.where(index == k, entries[k][..., None], out)
    return out


def stack_then_divide(
    numerators: Sequence[jax.Array], denominators: Sequence[jax.Array]
) -> jax.Array:
    """The quotients `numerators[k] / denominators[k]` stacked on a new last axis: selects
    (`stack_by_select`) and one division per entry (bit for bit).

    XLA CPU does not duplicate a per-frame division into a stack's entries but computes it in
    a pass of its own (benchmarks/NOTES.md, "invert"). Plain twin:
    `jnp.stack([n / d for n, d in zip(numerators, denominators)], axis=-1)`.
    """
    return stack_by_select(numerators) / stack_by_select(denominators)


def materialize(x: Any) -> Any:
    """`x` (a pytree of arrays), written to memory as it is before anything reads it.

    `jax.lax.optimization_barrier`: XLA otherwise fuses the computation of `x` into each of its
    consumers, re-evaluating it there (per output entry, per loop iteration or per later pass),
    or splits `x` into pieces (benchmarks/NOTES.md, "invert" and "refine"). Plain twin: `x`.
    """
    return jax.lax.optimization_barrier(x)


def all_of(conditions: Sequence[jax.Array]) -> jax.Array:
    """The element-wise logical and of boolean arrays of one shape, as a chain of `&`.

    XLA CPU fuses the chain with what follows, where a reduction over a stacked axis is a kernel
    of its own (benchmarks/NOTES.md, "refine"). Plain twin:
    `jnp.all(jnp.stack(conditions), axis=0)`.
    """
    return functools.reduce(jnp.logical_and, conditions)


@jax.custom_jvp
def sum_last_axis(terms: list[jax.Array]) -> tuple[jax.Array, ...]:
    """The sums of arrays of one shape over their last axis, as one variadic reduction.

    One kernel, into which XLA fuses the terms' computation: XLA CPU runs each reduction as a
    kernel of its own, each recomputing its inputs (benchmarks/NOTES.md, "refine"). The same
    sums to rounding (the order of the additions is XLA's either way). Plain twin:
    `tuple(jnp.sum(t, axis=-1) for t in terms)`.
    """
    zeros = tuple(jnp.zeros((), t.dtype) for t in terms)
    return jax.lax.reduce(
        tuple(terms),
        zeros,
        lambda a, b: tuple(x + y for x, y in zip(a, b, strict=True)),
        (terms[0].ndim - 1,),
    )


@sum_last_axis.defjvp
def _sum_last_axis_jvp(primals, tangents):
    # A variadic reduction with a custom body has no transpose rule; the tangents' plain sums
    # do, so reverse mode works too.
    ((terms,), (tangent_terms,)) = primals, tangents
    return sum_last_axis(terms), tuple(jnp.sum(t, axis=-1) for t in tangent_terms)


def cholesky_solve(A: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Solves `A x = b` for (..., n, n) symmetric positive definite `A`: `(x, ok)`.

    LAPACK's Cholesky factorisation and two triangular solves; a matrix that is not positive
    definite gives NaN, reported as `ok = False` (`ok` is whether every entry of `x` is finite).
    The factor comes from `cholesky_p` itself, without `lax.linalg.cholesky`'s masking of the
    upper triangle (a table that is a kernel of its own; the triangular solves never read that
    triangle) (benchmarks/NOTES.md, "refine"). The lower triangle of `A` is read. Plain twin:
    `jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A, lower=True), b[..., None])`.
    """
    L = jax.lax.linalg.cholesky_p.bind(A)
    solve = functools.partial(jax.lax.linalg.triangular_solve, left_side=True, lower=True)
    x = solve(L, solve(L, b[..., None]), transpose_a=True)[..., 0]
    return x, jnp.all(jnp.isfinite(x), axis=-1)


def diagonal(H: jax.Array) -> jax.Array:
    """The diagonals (..., n) of (..., n, n) matrices, read as every (n + 1)-th entry of the
    flattened matrix (bit for bit).

    `jnp.diagonal` is a gather whose index table XLA CPU hoists out of a loop as a kernel of its
    own (benchmarks/NOTES.md, "refine"). Plain twin: `jnp.diagonal(H, axis1=-2, axis2=-1)`.
    """
    n = H.shape[-1]
    return H.reshape(H.shape[:-2] + (n * n,))[..., :: n + 1]


def add_to_diagonal(H: jax.Array, d: jax.Array) -> jax.Array:
    """`H + diag(d)` for (..., n, n) `H` and (..., n) `d`, with `diag(d)` written through the
    flattened matrix: the rows `[d_i, 0, ..., 0]` of length n + 1, flattened and cut to n * n
    entries, put `d_i` at the diagonal positions (bit for bit).

    An identity matrix is a constant table that XLA CPU hoists out of a loop as a kernel of
    its own (benchmarks/NOTES.md, "refine"). Plain twin: `H + d[..., None] * jnp.eye(n)` (for
    finite `d`).
    """
    n = H.shape[-1]
    lead = H.shape[:-2]
    rows = jnp.concatenate([d[..., None], jnp.zeros_like(H)], axis=-1)  # (..., n, n + 1)
    return H + rows.reshape(lead + (n * (n + 1),))[..., : n * n].reshape(H.shape)


def retract_rows(R: jax.Array, t: jax.Array, delta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`[R, t] @ se3.exp(delta)` for (..., 3, 3) rotations `R`, (..., 3) `t` and (..., 6)
    twists `delta = (v, omega)`: the rotation and translation of the product (to rounding).

    Row by row, without forming `exp(omega)`: row i of `R exp(omega)` is `exp(-omega) R_i`
    (Rodrigues' formula applied to a vector); the translation is `R V v + t` with `V` the SO(3)
    left Jacobian. The matrix `exp(omega)` would take an identity table, a kernel of its own on
    XLA CPU (benchmarks/NOTES.md, "refine"). Plain twin: `T @ se3.exp(delta)`.
    """
    # Imported here: `_so3` imports this module (through `_quaternion`).
    from . import _so3

    v, omega = delta[..., :3], delta[..., 3:]
    a, b, c = _so3._coefficients(omega, "abc")
    diagonal = 1 - b * _so3._squared_angle(omega)
    rows = _so3._combine_apply(
        -omega[..., None, :], diagonal[..., None], a[..., None], b[..., None], R
    )
    return rows, matvec(R, _so3._combine_apply(omega, a, b, c, v)) + t


def inverse_power_of_two(x: jax.Array) -> jax.Array:
    """`2 ** -floor(log2(|x|))` for normal `x`, else 1; exact, from the exponent bits.

    `x >= 2 ** (emax - 1)` (1.7e38 in float32) gets `2 ** -(emax - 2)`, whose exponent is still
    normal. Bit operations only: `jnp.frexp` and a division lower to many more operations,
    which XLA, finding them expensive, does not fuse (benchmarks/NOTES.md, "invert"). Plain
    twin: `jnp.ldexp(1, -min(e - 1, emax - 2))` with `_, e = jnp.frexp(x)`, 1 where `x` is zero,
    subnormal, infinite or NaN. Piecewise constant: zero derivative wherever it has one.
    """
    info = jnp.finfo(x.dtype)
    int_dtype = jnp.dtype(f"int{8 * x.dtype.itemsize}")
    bias = info.maxexp - 1
    exponent = (jax.lax.bitcast_convert_type(x, int_dtype) >> info.nmant) & (2 * bias + 1)
    # 2^k has biased exponent k + bias; its reciprocal 2^-k has bias - k = 2 bias - exponent.
    reciprocal = jax.lax.bitcast_convert_type(
        (2 * bias - jnp.minimum(exponent, 2 * bias - 1)) << info.nmant, x.dtype
    )
    normal = (exponent > 0) & (exponent <= 2 * bias)  # not zero, subnormal, inf or NaN
    return jnp.where(normal, reciprocal, jnp.ones_like(x))


def inverse_by_select(
    md: list[list[jax.Array]], row_factors: list[jax.Array], t: list[jax.Array], shape
) -> jax.Array:
    """`[[M^-1, -M^-1 t], [0, 1]]` of shape `shape` (..., 4, 4), with
    `M^-1[i][j] = adj(md)[i][j] * row_factors[i]`, from the entries `md[i][j]` (...) of the
    scaled 3x3 blocks, the per-row factors and the entries `t[i]` (...) of the translations.

    Row i of `adj(md)` is the cross product of the columns i + 1 and i + 2, so every entry is
    one formula of the columns picked by its row index. Written so (selects on the row and
    column index, no concatenation), XLA CPU computes the whole (..., 4, 4) result in one
    vectorised loop; stacking the twelve entries makes it one loop per row, each rereading the
    frames (benchmarks/NOTES.md, "invert"). Bit for bit the same products as the plain twin:
    the entries `adjugate3_entries(md)[i][j] * row_factors[i]` and `-(M^-1 t)`, stacked
    (`_frames._inverse_entries`).
    """
    row = jax.lax.broadcasted_iota(jnp.int32, shape, len(shape) - 2)
    col = jax.lax.broadcasted_iota(jnp.int32, shape, len(shape) - 1)

    def e(x: jax.Array) -> jax.Array:  # (...) -> (..., 1, 1)
        return x[..., None, None]

    def by_row(values: list[jax.Array]) -> jax.Array:  # values[i] for rows i = 0, 1, 2
        return jnp.where(row == 0, values[0], jnp.where(row == 1, values[1], values[2]))

    m = [[e(x) for x in r] for r in md]
    a = [by_row([m[i][1], m[i][2], m[i][0]]) for i in range(3)]  # column row + 1
    b = [by_row([m[i][2], m[i][0], m[i][1]]) for i in range(3)]  # column row + 2
    factor = by_row([e(f) for f in row_factors])
    M_inv = [
        (a[(j + 1) % 3] * b[(j + 2) % 3] - a[(j + 2) % 3] * b[(j + 1) % 3]) * factor
        for j in range(3)
    ]
    t_inv = -(M_inv[0] * e(t[0]) + M_inv[1] * e(t[1]) + M_inv[2] * e(t[2]))
    top = jnp.where(
        col == 0, M_inv[0], jnp.where(col == 1, M_inv[1], jnp.where(col == 2, M_inv[2], t_inv))
    )
    return jnp.where(row == 3, (col == 3).astype(top.dtype), top)


@dataclasses.dataclass(frozen=True)
class PackedLayout:
    """How the fields of a dataclass state are packed into a few arrays (`packed_while_loop`).

    The fields of a group share a leading shape, the shape of its lowest-rank field; each field
    is either of that shape (packed as one column) or of that shape and one axis more (packed
    as that many columns), and the group is their concatenation on a last axis of columns.

    Attributes:
      cls: the state's dataclass.
      groups: the field names packed into each array, in order.
      widths: per group and field, the field's number of columns, or None for a field of the
        leading shape (one column).
    """

    cls: type
    groups: tuple[tuple[str, ...], ...]
    widths: tuple[tuple[int | None, ...], ...]

    @classmethod
    def of(cls, state: Any, groups: Sequence[Sequence[str]]) -> PackedLayout:
        """The layout of `state` (a dataclass instance of arrays) for the given groups.

        Raises:
          ValueError: the groups do not name every field exactly once, or a group's fields
            differ in dtype or in their leading shape.
        """
        names = [f.name for f in dataclasses.fields(state)]
        listed = [name for group in groups for name in group]
        if sorted(listed) != sorted(names):
            raise ValueError(f"groups must name each of the fields {names} once, got {listed}")
        widths = []
        for group in groups:
            arrays = [getattr(state, name) for name in group]
            lead = min((a.shape for a in arrays), key=len)
            fits = all(a.shape == lead or a.shape[:-1] == lead for a in arrays)
            if len({a.dtype for a in arrays}) > 1 or not fits:
                described = ", ".join(f"{n} {a.dtype}{a.shape}" for n, a in zip(group, arrays))
                raise ValueError(f"fields packed together must match: {described}")
            widths.append(tuple(None if a.shape == lead else a.shape[-1] for a in arrays))
        return cls(type(state), tuple(tuple(g) for g in groups), tuple(widths))

    def pack(self, state: Any) -> tuple[jax.Array, ...]:
        """The state's fields as one array per group, concatenated on their last axis."""
        packed = []
        for group, widths in zip(self.groups, self.widths, strict=True):
            arrays = [getattr(state, name) for name in group]
            if len(arrays) == 1:
                packed.append(arrays[0])
                continue
            parts = [a if w is not None else a[..., None] for a, w in zip(arrays, widths)]
            packed.append(jnp.concatenate(parts, axis=-1))
        return tuple(packed)

    def unpack(self, packed: Sequence[jax.Array]) -> Any:
        """The state of `pack`'s arrays, its fields read back by slicing the last axis."""
        fields = {}
        for array, group, widths in zip(packed, self.groups, self.widths, strict=True):
            if len(group) == 1:
                fields[group[0]] = array
                continue
            offset = 0
            for name, width in zip(group, widths, strict=True):
                if width is None:
                    fields[name] = array[..., offset]
                    offset += 1
                else:
                    fields[name] = array[..., offset : offset + width]
                    offset += width
        return self.cls(**fields)


def packed_while_loop(
    cond_fun: Callable[[_State], jax.Array],
    body_fun: Callable[[_State], _State],
    init_val: _State,
    groups: Sequence[Sequence[str]],
) -> _State:
    """`jax.lax.while_loop(cond_fun, body_fun, init_val)` for a dataclass state, with the loop
    carry packed into one array per group of fields (`PackedLayout`; bit for bit).

    On XLA CPU each loop-carried array is a kernel to initialise and often one to copy in every
    iteration, all ready at once (benchmarks/NOTES.md, "refine"). Plain twin:
    `jax.lax.while_loop(cond_fun, body_fun, init_val)` on the (registered) dataclass.
    """
    layout = PackedLayout.of(init_val, groups)
    carry = jax.lax.while_loop(
        lambda c: cond_fun(layout.unpack(c)),
        lambda c: layout.pack(body_fun(layout.unpack(c))),
        layout.pack(init_val),
    )
    return layout.unpack(carry)


# tan(pi/8)^2 and tan(3 pi/8)^2 (3 -+ 2 sqrt 2): the bounds of the reduction of `log_angle`.
_TAN_SQ_PI_8 = 0.17157287525380990239
_TAN_SQ_3PI_8 = 5.8284271247461900976
# Q(z) = (1 - atan(sqrt z) / sqrt z) / z on [0, tan(pi/8)^2], least-squares fits of the
# relative error on Chebyshev nodes (Lawson's iteration), largest relative error 1.6e-9 (degree
# 5, float32 and narrower) and 3.4e-18 (degree 11, float64), against mpmath at 50 digits.
_ATAN_Q = {
    4: (
        0.33333333280404706472,
        -0.19999977588183977953,
        0.142841663880821918,
        -0.1107161105410181105,
        0.086263054293427769136,
        -0.050519198070933177779,
    ),
    8: (
        0.3333333333333333322,
        -0.1999999999999980858,
        0.14285714285660766163,
        -0.11111111105240286736,
        0.090909087574370828598,
        -0.076922964816344702268,
        0.066664266864531955231,
        -0.058789485398429147816,
        0.052305905498276622961,
        -0.045521835008281820863,
        0.034585013893525921225,
        -0.016301039269813928165,
    ),
}


_RSQRT_START = {4: (jnp.int32, 0x5F375A86, 3), 8: (jnp.int64, 0x5FE6EB50C7B537A9, 4)}


@jax.custom_jvp
def rsqrt(x: jax.Array) -> jax.Array:
    """`1 / sqrt(x)` for positive normal `x`, by Newton's iteration from the exponent bits:
    multiplications and additions only, to 2 ulp in float32 and float64.

    XLA counts `sqrt`, `rsqrt` and division as expensive and never evaluates one in two
    fused consumers, so each becomes a kernel of its own that rereads its inputs; this form
    fuses anywhere (benchmarks/NOTES.md, "exp and log"). The start is the exponent halved
    and negated by an integer subtraction from a constant (Lomont 2003, "Fast inverse square
    root"; 0x5FE6EB50C7B537A9 for float64, Robertson 2012), within 3.5 % of the result, and
    each step `y + y (1/2 - x y^2 / 2)` squares the error (3 steps for float32, 4 for
    float64). The derivative is `-y^3 / 2`, of the result. Plain twin: `jax.lax.rsqrt`, to
    which other dtypes go.
    """
    if x.dtype not in (jnp.float32, jnp.float64):
        return jax.lax.rsqrt(x)
    int_dtype, magic, steps = _RSQRT_START[x.dtype.itemsize]
    bits = jax.lax.bitcast_convert_type(x, int_dtype)
    y = jax.lax.bitcast_convert_type(int_dtype(magic) - (bits >> 1), x.dtype)
    for _ in range(steps):
        y = y + y * (0.5 - 0.5 * (x * y) * y)  # x y first: x / 2 may be subnormal
    return y


@rsqrt.defjvp
def _rsqrt_jvp(primals, tangents):
    y = rsqrt(primals[0])
    return y, -0.5 * y * y * y * tangents[0]


def log_angle(w: jax.Array, n_sq: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`(f, c, g)` of a quaternion `(w, u)` of any positive scale (whose square is a normal
    number), `w >= 0`, `n^2 = |u|^2`: with `a = atan2(n, w)` (half the rotation angle),
    `f = 2 a / n` (so `phi = f u`), `c = a cot a` and `g = (1 - c) / n^2`, finite and exact to
    rounding everywhere, `u = 0` included (`f = 2 / w`, `c = 1`, `g = 1 / (3 w^2)`).

    Multiplications, additions and selects only, so that the whole log of a rotation fuses
    into one pass over its matrices: `a` by a polynomial, not `jnp.arctan2`, which XLA CPU
    evaluates as a scalar library call per element, and the one square root and the
    divisions by `rsqrt` (benchmarks/NOTES.md, "exp and log"). Plain twin: `_so3._log_angle`.
    The argument is reduced to `|t| <= tan(pi/8)`: `a = atan(n / w)` below `n = tan(pi/8) w`,
    `pi/4 + atan((n - w) / (n + w))` up to `tan(3 pi/8) w`, `pi/2 - atan(w / n)` beyond, and
    `atan(t) = t (1 - t^2 Q(t^2))`. In the first range `f = 2 (1 - z Q) / w`, `c = 1 - z Q` and
    `g = Q / w^2` with `z = n^2 / w^2`: no square root of `n^2`, no cancellation at `u = 0`.
    """
    coefficients = _ATAN_Q[8 if jnp.dtype(w.dtype).itemsize >= 8 else 4]
    w_sq = w * w
    near = n_sq <= _TAN_SQ_PI_8 * w_sq  # the first range, identity included
    far = n_sq > _TAN_SQ_3PI_8 * w_sq  # the last range, half-turns included
    r = rsqrt(jnp.where(near, w_sq, n_sq))  # 1 / w in the first range, 1 / n beyond
    n = n_sq * r
    w_plus_n = jnp.where(near | far, 1.0, w + n)
    t = jnp.where(near, n_sq * r * r, jnp.where(far, -w * r, (n - w) * rsqrt(w_plus_n * w_plus_n)))
    z = jnp.where(near, t, t * t)
    q = horner(z, coefficients)
    p = 1 - z * q  # atan(sqrt z) / sqrt z
    offset = jnp.where(far, jnp.pi / 2, jnp.pi / 4).astype(w.dtype)
    a = jnp.where(near, p, offset + t * p)  # a w / n in the first range, a beyond
    c = jnp.where(near, p, a * w * r)
    return 2 * a * r, c, jnp.where(near, q, 1 - c) * r * r

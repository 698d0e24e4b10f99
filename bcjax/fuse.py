"""Small linear algebra as elementwise arithmetic, so that XLA fuses a whole MJX step.

``elementwise(f)`` traces ``f`` (per element, before vmap) and evaluates its jaxpr again with
three kinds of equation rewritten, everything else bound as traced:

- ``dot_general`` whose contraction is at most SMALL long: a broadcast multiply and a sum
  over the contracted axis, in float32 ("highest" precision);
- ``cholesky`` and ``triangular_solve`` of matrices at most SMALL wide: the textbook
  recurrences unrolled into scalar arithmetic over the batch axes.

Why: mjx.step on the Panda issues 78 small dot_generals (3-vectors, 3x3 rotations, 6x7
Jacobians), two 7x7 Cholesky factorisations and four triangular solves per step. On a GPU each
becomes its own library call (batched GEMM, cuSOLVER, cuBLAS trsm) between fusions, with its
inputs and outputs round-tripping memory; written as elementwise arithmetic they fuse with
their neighbours. The same lever made bcjax.fk 20x faster than batched 4x4 products (issue
16). The arithmetic is MJX's: the same operations on the same values, summed in a possibly
different order, and always in full float32 (the library dots ran at the default precision).

Nested ``jit`` calls are inlined. Everything is staged, constants included: XLA folds what is
constant. (Evaluating the equations on constants eagerly instead tripled the trace time of a
step, 3.5 -> 10.7 s on this project's CPU, for the same program.)
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax.extend import core as jcore

#: Contractions and matrices up to this size are rewritten; larger ones are left to XLA.
SMALL = 16


def _dot_general(x, y, *, dimension_numbers, precision=None, preferred_element_type=None, **_):
    """dot_general as multiply and sum: batch dims, then x's free dims, then y's, as lax does."""
    (xc, yc), (xb, yb) = dimension_numbers
    xf = [i for i in range(x.ndim) if i not in xc and i not in xb]
    yf = [i for i in range(y.ndim) if i not in yc and i not in yb]
    k = math.prod(x.shape[i] for i in xc)
    nb = len(xb)
    xt = jnp.transpose(x, (*xb, *xf, *xc)).reshape(tuple(x.shape[i] for i in (*xb, *xf)) + (k,))
    yt = jnp.transpose(y, (*yb, *yf, *yc)).reshape(tuple(y.shape[i] for i in (*yb, *yf)) + (k,))
    # x: (b..., xf..., 1..., k), y: (b..., 1..., yf..., k)
    xt = xt.reshape(xt.shape[:-1] + (1,) * len(yf) + (k,))
    yt = yt.reshape(yt.shape[:nb] + (1,) * len(xf) + yt.shape[nb:])
    out = jnp.sum(xt * yt, axis=-1)
    dtype = preferred_element_type or jnp.result_type(x, y)
    return out.astype(dtype)


def _cholesky(a, **_):
    """The lower Cholesky factor of a (..., n, n), upper triangle zero (lax.linalg.cholesky's layout)."""
    n = a.shape[-1]
    low = [[None] * n for _ in range(n)]
    zero = jnp.zeros_like(a[..., 0, 0])
    for j in range(n):
        s = a[..., j, j] - sum((low[j][k] ** 2 for k in range(j)), zero)
        low[j][j] = jnp.sqrt(s)
        for i in range(j + 1, n):
            t = a[..., i, j] - sum((low[i][k] * low[j][k] for k in range(j)), zero)
            low[i][j] = t / low[j][j]
    rows = [jnp.stack([low[i][j] if j <= i else zero for j in range(n)], -1) for i in range(n)]
    return jnp.stack(rows, -2)


def _solve_left(a, b, lower: bool, unit: bool):
    """x with a x = b, a (..., n, n) triangular (only its ``lower`` or upper triangle read), b (..., n, m)."""
    n = a.shape[-1]
    order = range(n) if lower else range(n - 1, -1, -1)
    x = [None] * n
    for i in order:
        r = b[..., i, :]
        for k in range(i) if lower else range(i + 1, n):
            r = r - a[..., i, k, None] * x[k]
        x[i] = r if unit else r / a[..., i, i, None]
    return jnp.stack(x, -2)


def _triangular_solve(a, b, *, left_side, lower, transpose_a, conjugate_a, unit_diagonal, **_):
    """lax.linalg.triangular_solve for real a: op(a) x = b (left) or x op(a) = b (right)."""
    if transpose_a:
        a, lower = jnp.swapaxes(a, -1, -2), not lower
    if left_side:
        return _solve_left(a, b, lower, unit_diagonal)
    # x a = b  <=>  a^T x^T = b^T
    xt = _solve_left(jnp.swapaxes(a, -1, -2), jnp.swapaxes(b, -1, -2), not lower, unit_diagonal)
    return jnp.swapaxes(xt, -1, -2)


def _small_dot(eqn) -> bool:
    (xc, _), _ = eqn.params["dimension_numbers"]
    x = eqn.invars[0].aval
    return math.prod(x.shape[i] for i in xc) <= SMALL and jnp.issubdtype(x.dtype, jnp.floating)


def _small_matrix(eqn) -> bool:
    a = eqn.invars[0].aval
    return a.shape[-1] <= SMALL and jnp.issubdtype(a.dtype, jnp.floating) and not jnp.issubdtype(a.dtype, jnp.complexfloating)


_RULES = {
    "dot_general": (_small_dot, _dot_general),
    "cholesky": (_small_matrix, _cholesky),
    "triangular_solve": (_small_matrix, _triangular_solve),
}
_INLINE = ("jit", "pjit", "closed_call")


def _eval(jaxpr: jcore.Jaxpr, consts, args):
    env = {}

    def read(v):
        return v.val if isinstance(v, jcore.Literal) else env[v]

    for v, x in zip(jaxpr.constvars, consts):
        env[v] = x
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        if name in _INLINE:
            sub = eqn.params["jaxpr"]
            outs = _eval(sub.jaxpr, sub.consts, ins)
        elif name in _RULES and _RULES[name][0](eqn):
            outs = [_RULES[name][1](*ins, **eqn.params)]
        else:
            outs = eqn.primitive.bind(*ins, **eqn.primitive.get_bind_params(eqn.params))
            outs = outs if eqn.primitive.multiple_results else [outs]
        for v, x in zip(eqn.outvars, outs):
            if not isinstance(v, jcore.DropVar):
                env[v] = x
    return [read(v) for v in jaxpr.outvars]


def elementwise(f):
    """``f`` with its small dots, Cholesky factorisations and triangular solves as elementwise arithmetic.

    Args:
        f: A function of arrays (a pytree in, a pytree out), traced once per input shape.

    Returns:
        A function with f's signature and values (to float32 rounding), composable with jit, vmap
        and grad. Apply it to the per-element function and vmap the result, so that the
        unrolled arithmetic runs over the batch.
    """

    @functools.wraps(f)
    def wrapped(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        closed, out_shape = jax.make_jaxpr(lambda *a: f(*jax.tree_util.tree_unflatten(tree, a)), return_shape=True)(*flat)
        outs = _eval(closed.jaxpr, closed.consts, flat)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped

"""The scalar rules of bcjax.sim.fuse: how each primitive acts on object arrays of scalars.

A value is a numpy array of objects, one per element, each a constant (a numpy scalar, known at trace
time) or a rank-0 JAX value. Moving data rearranges the objects; arithmetic is one rank-0 operation per
element with constants folded and exact zeros and ones skipped; products, reductions, cumsum, Cholesky
and triangular solves are written out element by element. bcjax.sim.fuse's interpreter calls these.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

#: Contractions and matrices up to this size are written out; larger ones are evaluated as written.
SMALL = 16
#: Operations that only move data: the positions of their data operands (the rest must be constant).
_MOVES = {
    "slice": (0,),
    "squeeze": (0,),
    "broadcast_in_dim": (0,),
    "reshape": (0,),
    "transpose": (0,),
    "rev": (0,),
    "copy": (0,),
    "tile": (0,),
    "gather": (0,),
    "dynamic_slice": (0,),
    "dynamic_update_slice": (0, 1),
    "pad": (0, 1),
    "scatter": (0, 2),
    "split": (0,),
    "concatenate": None,
    "stack": None,  # None: every operand is data
}


def _idiv(a, b):
    q = np.abs(a) // np.abs(b)
    return np.where((a < 0) != (b < 0), -q, q)


#: Elementwise operations on constants, in numpy (folding each through JAX's eager dispatch would make a trace slow).
_NP = {
    "add": np.add,
    "sub": np.subtract,
    "mul": np.multiply,
    "neg": np.negative,
    "max": np.maximum,
    "min": np.minimum,
    "lt": np.less,
    "le": np.less_equal,
    "gt": np.greater,
    "ge": np.greater_equal,
    "eq": np.equal,
    "ne": np.not_equal,
    "and": np.bitwise_and,
    "or": np.bitwise_or,
    "xor": np.bitwise_xor,
    "not": np.invert,
    "rem": np.fmod,
    "sign": np.sign,
    "abs": np.abs,
    "floor": np.floor,
    "ceil": np.ceil,
    "sin": np.sin,
    "cos": np.cos,
    "sqrt": np.sqrt,
    "exp": np.exp,
    "log": np.log,
    "tanh": np.tanh,
    "square": np.square,
    "div": lambda a, b: _idiv(a, b) if np.issubdtype(np.asarray(a).dtype, np.integer) else np.divide(a, b),
    "select_n": lambda p, *c: np.choose(np.asarray(p).astype(np.int32), c),
    "stop_gradient": lambda a: a,
}
#: Data-moving operations in numpy, on constant and object arrays alike.
_NP_MOVES = {
    "slice": lambda x, start_indices, limit_indices, strides=None, **_: x[
        tuple(slice(a, b, c) for a, b, c in zip(start_indices, limit_indices, strides or (1,) * len(start_indices)))
    ],
    "squeeze": lambda x, dimensions, **_: np.squeeze(x, axis=tuple(dimensions)),
    "broadcast_in_dim": lambda x, shape, broadcast_dimensions, **_: np.broadcast_to(
        np.reshape(
            x, [x.shape[broadcast_dimensions.index(i)] if i in broadcast_dimensions else 1 for i in range(len(shape))]
        ),
        shape,
    ),
    "reshape": lambda x, new_sizes, dimensions=None, **_: np.reshape(
        x if dimensions is None else np.transpose(x, dimensions), new_sizes
    ),
    "transpose": lambda x, permutation, **_: np.transpose(x, permutation),
    "rev": lambda x, dimensions, **_: np.flip(x, tuple(dimensions)),
    "copy": lambda x, **_: x,
    "concatenate": lambda *xs, dimension, **_: np.concatenate(xs, axis=dimension),
}
_ELEMENTWISE = {
    "add",
    "sub",
    "mul",
    "div",
    "neg",
    "max",
    "min",
    "select_n",
    "lt",
    "le",
    "gt",
    "ge",
    "eq",
    "ne",
    "and",
    "or",
    "not",
    "xor",
    "rem",
    "sign",
    "abs",
    "floor",
    "ceil",
    "round",
    "sin",
    "cos",
    "tan",
    "sqrt",
    "rsqrt",
    "exp",
    "log",
    "log1p",
    "expm1",
    "tanh",
    "atan2",
    "pow",
    "integer_pow",
    "convert_element_type",
    "square",
    "logistic",
    "clamp",
    "is_finite",
    "asin",
    "acos",
    "atan",
    "sinh",
    "cosh",
    "exp2",
    "stop_gradient",
    "reduce_precision",
    "cbrt",
    "erf",
    "nextafter",
    "shift_left",
    "shift_right_logical",
    "shift_right_arithmetic",
}
_REDUCE = {
    "reduce_sum": lax.add_p,
    "reduce_max": lax.max_p,
    "reduce_min": lax.min_p,
    "reduce_and": lax.and_p,
    "reduce_or": lax.or_p,
}


def _const(x) -> bool:
    return isinstance(x, (np.generic, int, float, bool)) or (isinstance(x, np.ndarray) and x.dtype != object)


def _pack(items, shape) -> np.ndarray:
    """An object array of the given items (assigned one by one: numpy would convert JAX values)."""
    o = np.empty(len(items), object)
    for i, e in enumerate(items):
        o[i] = e
    return o.reshape(shape)


def _obj(x) -> np.ndarray:
    """x as an object array (constants become numpy scalars, keeping their dtype)."""
    if isinstance(x, np.ndarray) and x.dtype == object:
        return x
    a = np.asarray(x)
    return _pack(list(a.reshape(-1)), a.shape)


def _eager(prim, args, params):
    """prim on constants, now (on the CPU): numpy out."""
    with jax.ensure_compile_time_eval(), jax.default_device(jax.devices("cpu")[0]):
        out = prim.bind(*[np.asarray(a) for a in args], **params)
    return [np.asarray(o) for o in out] if prim.multiple_results else np.asarray(out)


def _scalar(x):
    return np.asarray(x)[()] if isinstance(x, np.ndarray) else x


def _is(x, v) -> bool:
    return isinstance(x, np.generic) and x.dtype != np.bool_ and x == v


def _fold(prim, args, params, dtype):
    """An elementwise op on constants: numpy where it has the op, else JAX's eager dispatch."""
    name = prim.name
    if name in _NP:
        with np.errstate(all="ignore"):
            return np.asarray(_NP[name](*[np.asarray(a) for a in args]), dtype)
    if name == "convert_element_type":
        return np.asarray(args[0]).astype(dtype)
    if name == "integer_pow":
        return np.asarray(np.asarray(args[0]) ** params["y"], dtype)
    return np.asarray(_eager(prim, args, params), dtype)


def _elem(prim, args, params, dtype):
    """One element of an elementwise op: constants folded, exact zeros and ones skipped."""
    if all(_const(a) for a in args):
        return _scalar(_fold(prim, args, params, dtype))
    name = prim.name
    if name == "mul":
        a, b = args
        if _is(a, 0) or _is(b, 0):
            return np.zeros((), dtype)[()]
        if _is(a, 1) and getattr(b, "dtype", None) == dtype:
            return b
        if _is(b, 1) and getattr(a, "dtype", None) == dtype:
            return a
    elif name == "add":
        a, b = args
        if _is(a, 0) and getattr(b, "dtype", None) == dtype:
            return b
        if _is(b, 0) and getattr(a, "dtype", None) == dtype:
            return a
    elif name == "sub":
        if _is(args[1], 0) and getattr(args[0], "dtype", None) == dtype:
            return args[0]
    elif name == "select_n" and _const(args[0]):
        return args[1 + int(args[0])]
    return prim.bind(*args, **params)


@functools.cache
def _own(prim) -> dict:
    """The parameters that this JAX version's tracing gives ``prim`` (e.g. mul's out_dtype), for the
    operations this module issues itself."""
    fn, n = {
        lax.add_p: (lax.add, 2),
        lax.sub_p: (lax.sub, 2),
        lax.mul_p: (lax.mul, 2),
        lax.div_p: (lax.div, 2),
        lax.max_p: (lax.max, 2),
        lax.min_p: (lax.min, 2),
        lax.sqrt_p: (lax.sqrt, 1),
        lax.and_p: (lax.bitwise_and, 2),
        lax.or_p: (lax.bitwise_or, 2),
    }[prim]
    return dict(
        jax.make_jaxpr(fn)(*[np.float32(1) if prim not in (lax.and_p, lax.or_p) else np.True_] * n).jaxpr.eqns[0].params
    )


def _binary(prim, a, b, dtype):
    return _elem(prim, (a, b), _own(prim), dtype)


def _elementwise(prim, ins, params, aval):
    objs = np.broadcast_arrays(*[_obj(x) for x in ins])
    flat = [o.reshape(-1) for o in objs]
    return _pack([_elem(prim, args, params, aval.dtype) for args in zip(*flat)], aval.shape)


def _sum(items, prim, dtype):
    items = list(items)
    if not items:
        return None
    while len(items) > 1:  # a balanced tree: shorter dependency chains
        items = [
            _binary(prim, items[i], items[i + 1], dtype) if i + 1 < len(items) else items[i]
            for i in range(0, len(items), 2)
        ]
    return items[0]


def _reduce(name, x, axes, aval):
    x = _obj(x)
    keep = [i for i in range(x.ndim) if i not in axes]
    xt = np.transpose(x, keep + list(axes)).reshape(aval.shape + (math.prod(x.shape[i] for i in axes),))
    out = np.empty(aval.shape, object)
    for idx in np.ndindex(*aval.shape):
        out[idx] = _sum(xt[idx], _REDUCE[name], aval.dtype)
    return out


def _cumsum(x, axis, reverse, aval):
    x = np.moveaxis(_obj(x), axis, -1)
    out = np.empty(x.shape, object)
    n = x.shape[-1]
    for idx in np.ndindex(*x.shape[:-1]):
        acc = None
        for i in range(n - 1, -1, -1) if reverse else range(n):
            acc = x[idx + (i,)] if acc is None else _binary(lax.add_p, acc, x[idx + (i,)], aval.dtype)
            out[idx + (i,)] = acc
    return np.moveaxis(out, -1, axis)


def _dot_general(x, y, dimension_numbers, aval, **_):
    (xc, yc), (xb, yb) = dimension_numbers
    x, y = _obj(x), _obj(y)
    xf = [i for i in range(x.ndim) if i not in xc and i not in xb]
    yf = [i for i in range(y.ndim) if i not in yc and i not in yb]
    k = math.prod(x.shape[i] for i in xc)
    bs = [x.shape[i] for i in xb]
    nx, ny = math.prod(x.shape[i] for i in xf), math.prod(y.shape[i] for i in yf)
    xt = np.transpose(x, (*xb, *xf, *xc)).reshape((math.prod(bs), nx, k))
    yt = np.transpose(y, (*yb, *yf, *yc)).reshape((math.prod(bs), ny, k))
    dt = aval.dtype
    out = np.empty((xt.shape[0], xt.shape[1], yt.shape[1]), object)
    for b in range(xt.shape[0]):
        for i in range(xt.shape[1]):
            for j in range(yt.shape[1]):
                terms = [_binary(lax.mul_p, _cast(xt[b, i, t], dt), _cast(yt[b, j, t], dt), dt) for t in range(k)]
                terms = [t for t in terms if not _is(t, 0)]
                out[b, i, j] = _sum(terms, lax.add_p, dt) if terms else np.zeros((), dt)[()]
    return out.reshape(aval.shape)


def _small_dot(eqn) -> bool:
    (xc, _), _ = eqn.params["dimension_numbers"]
    return math.prod(eqn.invars[0].aval.shape[i] for i in xc) <= SMALL


def _cast(v, dtype):
    if _const(v):
        return np.asarray(v, dtype)[()]
    return v if v.dtype == dtype else lax.convert_element_type(v, dtype)


def _cholesky(a, aval, **_):
    a = _obj(a)
    n, dt = a.shape[-1], aval.dtype
    out = np.empty(a.shape, object)
    for bidx in np.ndindex(*a.shape[:-2]):
        low = {}
        for j in range(n):
            s = _sum([_binary(lax.mul_p, low[j, k], low[j, k], dt) for k in range(j)], lax.add_p, dt)
            d = a[bidx + (j, j)] if s is None else _binary(lax.sub_p, a[bidx + (j, j)], s, dt)
            low[j, j] = _elem(lax.sqrt_p, (d,), _own(lax.sqrt_p), dt)
            for i in range(j + 1, n):
                s = _sum([_binary(lax.mul_p, low[i, k], low[j, k], dt) for k in range(j)], lax.add_p, dt)
                t = a[bidx + (i, j)] if s is None else _binary(lax.sub_p, a[bidx + (i, j)], s, dt)
                low[i, j] = _binary(lax.div_p, t, low[j, j], dt)
        for i in range(n):
            for j in range(n):
                out[bidx + (i, j)] = low[i, j] if j <= i else np.zeros((), dt)[()]
    return out


def _solve_left(a, b, lower, unit, dt):
    """x with a x = b for one (n, n) triangular a and (n, m) b, object arrays."""
    n, m = b.shape
    x = np.empty((n, m), object)
    for i in range(n) if lower else range(n - 1, -1, -1):
        for c in range(m):
            r = b[i, c]
            for k in range(i) if lower else range(i + 1, n):
                r = _binary(lax.sub_p, r, _binary(lax.mul_p, a[i, k], x[k, c], dt), dt)
            x[i, c] = r if unit else _binary(lax.div_p, r, a[i, i], dt)
    return x


def _triangular_solve(a, b, aval, *, left_side, lower, transpose_a, conjugate_a, unit_diagonal, **_):
    a, b = _obj(a), _obj(b)
    out = np.empty(aval.shape, object)
    for idx in np.ndindex(*aval.shape[:-2]):
        ai, bi, lo = a[idx], b[idx], lower
        if transpose_a:
            ai, lo = ai.T, not lo
        if left_side:
            out[idx] = _solve_left(ai, bi, lo, unit_diagonal, aval.dtype)
        else:  # x a = b  <=>  a^T x^T = b^T
            out[idx] = _solve_left(ai.T, bi.T, not lo, unit_diagonal, aval.dtype).T
    return out


def _labels(x, start):
    return (start + np.arange(x.size, dtype=np.int32)).reshape(np.shape(x))


def _move(eqn, ins, data_pos):
    """A data-moving op: run it on the data operands' labels, then pick the objects by label."""
    params = dict(eqn.primitive.get_bind_params(eqn.params))
    name = eqn.primitive.name
    if data_pos is None:
        data_pos = tuple(range(len(ins)))
    if name in _NP_MOVES:
        xs = [_obj(x) for x in ins] if not all(_const(x) for x in ins) else [np.asarray(x) for x in ins]
        return [np.asarray(_NP_MOVES[name](*xs, **params))]
    if any(not _const(x) for i, x in enumerate(ins) if i not in data_pos):
        return None  # data-dependent indices
    pool, args, start = [], list(ins), 1  # label 0: a filled (out-of-bounds) element
    for i in data_pos:
        o = _obj(ins[i])
        pool.extend(o.reshape(-1))
        args[i] = _labels(o, start)
        start += o.size
    if name == "gather":
        params["fill_value"] = 0
    lab = _eager(eqn.primitive, args, params)
    labs = lab if eqn.primitive.multiple_results else [lab]
    outs = []
    for lab, v in zip(labs, eqn.outvars):
        fill = 0
        if name == "gather" and np.any(lab == 0):
            fill = eqn.params.get("fill_value")
            fill = np.nan if fill is None and jnp.issubdtype(v.aval.dtype, jnp.floating) else (fill or 0)
        outs.append(
            _pack([pool[i - 1] if i > 0 else np.asarray(fill, v.aval.dtype)[()] for i in lab.reshape(-1)], lab.shape)
        )
    return outs


def _scatter_add(eqn, ins):
    operand, idx, upd = ins
    if not _const(idx):
        return None
    uo, oo = _obj(upd), _obj(operand)
    dt = eqn.outvars[0].aval.dtype
    params = dict(eqn.primitive.get_bind_params(eqn.params))
    eye = np.eye(uo.size, dtype=np.float32).reshape((uo.size,) + uo.shape)
    try:
        with jax.ensure_compile_time_eval(), jax.default_device(jax.devices("cpu")[0]):
            hits = np.asarray(
                jax.vmap(lambda u: eqn.primitive.bind(np.zeros(oo.shape, np.float32), np.asarray(idx), u, **params))(
                    eye
                )
            )
    except Exception:  # noqa: BLE001  (e.g. an integer update rule): evaluated as written
        return None
    hits = hits.reshape(uo.size, -1)
    out = np.empty(oo.shape, object)
    uf = uo.reshape(-1)
    for s in range(oo.size):  # each update lands in one place (or none): hits is 0/1
        terms = [oo.reshape(-1)[s]] + [uf[u] for u in np.nonzero(hits[:, s])[0]]
        out.reshape(-1)[s] = _sum(terms, lax.add_p, dt)
    return [out]

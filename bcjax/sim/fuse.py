"""MJX's step as scalar arithmetic: every array split into its elements, so that XLA fuses a whole step.

``scalarise(f)`` traces ``f`` per element (before vmap) and evaluates its jaxpr again on object arrays:
each array value becomes a numpy array of objects, one per element, each either a constant (a numpy
scalar, known at trace time) or a rank-0 JAX value. Then

- moving data (slice, reshape, transpose, broadcast, concatenate, gather and scatter at constant
  indices, ...) is free: it only rearranges the objects (found by running the operation once on the
  elements' labels, integers);
- arithmetic is one rank-0 operation per element, with constants folded at trace time and exact
  zeros and ones skipped (a 7x7 product with a sparse factor costs only its nonzero terms; a product
  with a constant zero is taken as zero, which assumes the other factor finite);
- dot_general, reductions, cumsum, Cholesky and triangular solves are written out element by element.

Under jax.vmap every rank-0 operation acts on a (B,) column: structure of arrays, with no small
matrices in the program at all, which XLA fuses into few loop kernels. Anything else (data-dependent
indices, sort of data, control flow, products and factorisations larger than SMALL) is evaluated as
written on the re-assembled arrays.

Why: mjx.step on the Panda is thousands of small array operations (dot_generals of 3-vectors, 3x3
rotations and 6x7 Jacobians, 7x7 Cholesky factorisations, triangular solves, many slices and
gathers). Batched, each small matrix is a (B, 3, 3) or (B, 7, 7) array whose kernels read and
write memory; as scalars the step is multiply-adds on (B,) columns, the lever that made bcjax.fk
faster than batched 4x4 products (issue 16; python -m bcjax.bench fk). The arithmetic is MJX's, with products
summed in a possibly different order and in full float32. The model must be a constant where the step
is traced (bcjax.sim.sim_model makes it so); a traced model is staged as written, correct but unfolded.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

from bcjax.sim.scalar_ops import (
    _ELEMENTWISE,
    _MOVES,
    _NP,
    _NP_MOVES,
    _REDUCE,
    SMALL,
    _cholesky,
    _const,
    _cumsum,
    _dot_general,
    _eager,
    _elementwise,
    _fold,
    _move,
    _pack,
    _reduce,
    _scatter_add,
    _small_dot,
    _triangular_solve,
)

_INLINE = ("jit", "pjit", "closed_call")


def _assemble(x, aval):
    """An object array back to one array (of rank-0 values stacked)."""
    if isinstance(x, jax.core.Tracer):
        return x
    if _const(x):
        return jnp.asarray(x, aval.dtype)
    flat = [jnp.asarray(e, aval.dtype) if _const(e) else e for e in x.reshape(-1)]
    return jnp.stack(flat).reshape(aval.shape) if flat else jnp.zeros(aval.shape, aval.dtype)


def _split_in(x, aval):
    """An input array into an object array of its elements (rank-0 values)."""
    flat = jnp.reshape(x, (-1,))
    return _pack([lax.index_in_dim(flat, i, keepdims=False) for i in range(flat.shape[0])], aval.shape)


def _fallback(eqn, ins):
    args = [_assemble(x, v.aval) for x, v in zip(ins, eqn.invars)]
    outs = eqn.primitive.bind(*args, **eqn.primitive.get_bind_params(eqn.params))
    outs = outs if eqn.primitive.multiple_results else [outs]
    return [_split_in(o, v.aval) for o, v in zip(outs, eqn.outvars)]


def _eval(jaxpr: jcore.Jaxpr, consts, args):
    env = {}

    def read(v):
        return np.asarray(v.val, v.aval.dtype) if isinstance(v, jcore.Literal) else env[v]

    for v, x in zip(jaxpr.constvars, consts):
        env[v] = x if isinstance(x, jax.core.Tracer) else np.asarray(x)  # a tracer: staged, split when needed
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        avals = [v.aval for v in eqn.outvars]
        outs = None
        if any(isinstance(x, jax.core.Tracer) for x in ins):  # staged arrays (a traced model)
            if all(_const(x) or isinstance(x, jax.core.Tracer) for x in ins) and name not in _INLINE:
                outs = eqn.primitive.bind(*ins, **eqn.primitive.get_bind_params(eqn.params))
                outs = outs if eqn.primitive.multiple_results else [outs]
            else:
                ins = [_split_in(x, v.aval) if isinstance(x, jax.core.Tracer) else x for x, v in zip(ins, eqn.invars)]
        if outs is not None:
            pass
        elif all(a.size == 0 for a in avals) and not eqn.primitive.multiple_results:
            outs = [np.zeros(avals[0].shape, avals[0].dtype)]
        elif name in _INLINE:
            sub = eqn.params["jaxpr"]
            outs = _eval(sub.jaxpr, sub.consts, ins)
        elif all(_const(x) for x in ins) and (name in _NP or name in ("convert_element_type", "integer_pow")):
            outs = [
                _fold(
                    eqn.primitive, np.broadcast_arrays(*[np.asarray(x) for x in ins]), eqn.params, avals[0].dtype
                ).reshape(avals[0].shape)
            ]
        elif all(_const(x) for x in ins) and name in _NP_MOVES:
            outs = _move(eqn, ins, None)
        elif all(_const(x) for x in ins):
            try:
                o = _eager(eqn.primitive, ins, eqn.primitive.get_bind_params(eqn.params))
                outs = o if eqn.primitive.multiple_results else [o]
            except Exception:  # noqa: BLE001  (a primitive that cannot run eagerly: stage it)
                outs = None
        if outs is not None:
            pass
        elif name in _MOVES:
            outs = _move(eqn, ins, _MOVES[name])
        elif name in _ELEMENTWISE:
            outs = [_elementwise(eqn.primitive, ins, eqn.params, avals[0])]
        elif name in _REDUCE:
            outs = [_reduce(name, ins[0], tuple(eqn.params["axes"]), avals[0])]
        elif name == "cumsum":
            outs = [_cumsum(ins[0], eqn.params["axis"], eqn.params["reverse"], avals[0])]
        elif name == "dot_general" and _small_dot(eqn):
            outs = [_dot_general(*ins, aval=avals[0], **eqn.params)]
        elif name in ("cholesky", "triangular_solve") and eqn.invars[0].aval.shape[-1] > SMALL:
            outs = None
        elif name == "cholesky":
            outs = [_cholesky(ins[0], avals[0])]
        elif name == "triangular_solve":
            outs = [_triangular_solve(*ins, aval=avals[0], **eqn.params)]
        elif name == "scatter-add":
            outs = _scatter_add(eqn, ins)
        if outs is None:
            outs = _fallback(eqn, ins)
        for v, x in zip(eqn.outvars, outs):
            if not isinstance(v, jcore.DropVar):
                env[v] = x
    return [read(v) for v in jaxpr.outvars]


def scalarise(f):
    """``f`` evaluated element by element (see the module's docstring); apply it per element, then vmap.

    Args:
        f: A function of arrays (a pytree in, a pytree out), traced once per input shape.

    Returns:
        A function with f's signature and values (to float32 rounding), composable with jit, vmap and grad.
    """

    @functools.wraps(f)
    def wrapped(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        closed, out_shape = jax.make_jaxpr(lambda *a: f(*jax.tree_util.tree_unflatten(tree, a)), return_shape=True)(
            *flat
        )
        ins = [_split_in(x, v.aval) for x, v in zip(flat, closed.jaxpr.invars)]
        outs = _eval(closed.jaxpr, closed.consts, ins)
        outs = [_assemble(o, v.aval) for o, v in zip(outs, closed.jaxpr.outvars)]
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped


__all__ = ["SMALL", "scalarise"]

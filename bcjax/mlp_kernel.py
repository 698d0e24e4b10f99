"""The imitation term's gradient as one GPU kernel: the MLP's forward and backward pass per tile of samples.

On a GPU the paper's full-batch epoch (9,000 x 64 products, ReLU, MSE, Adam) is a dozen small cuBLAS
calls and their epilogues, each far below the chip's rate: 70-90 us an epoch on an H100 or H200. Here one
Pallas (Triton) kernel runs the whole forward and backward pass of a tile of ``tile`` samples in one
program, keeping its activations on chip, and writes that tile's share of the gradient; XLA sums the
shares and applies Adam. An epoch is then this kernel, one reduction and the optimizer's update.

It pays at TF32 only. On one H100 the paper's 10k epochs take 0.46 s at TF32 ("high") against 0.71 s
for XLA at TF32 and 0.93 s for XLA at float32, in the same run; at float32 ("highest", IEEE products
on the CUDA cores) it takes 1.10 s, slower than XLA (bench/probes/train_pallas_h100.json).

Layout: every width is padded to a power of two of at least 16 (Triton's smallest product), inputs
3 -> 16 and outputs 7 -> 16, with zeros; padded weights get zero gradient, so Adam leaves them zero
and the real entries follow exactly the unpadded update. ``pad_net`` / ``unpad_net`` convert a
parameter tree (or an optimizer state holding such trees) between the two layouts.

What it computes is ``bcjax.loss.imitation_loss("mse", ...)`` and its gradient with respect to the
network's weights, for a network without a log-std head, with the data's normalisation applied
outside (``prepare``). On CPUs (tests) it runs through Pallas's interpreter.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from bcjax.model import architecture

#: Triton's smallest product dimension: every padded width is a power of two at least this.
LANE = 16
#: Samples per program (a power of two); the tile's activations stay on chip. The smallest tile is the
#: fastest: on one H100, 10k epochs at TF32 take 0.46 s at 16 samples and 4 warps (0.50 s at 8 warps,
#: 0.53 s at 2), and at float32 1.10 s at 16 and 2.1 s at 32 (one H200: 9.6 s at 64, 16.4 s at 128;
#: bench/probes/train_pallas_*.json). Likely the larger tiles' live activations spill out of the
#: registers; not profiled.
TILE = 16
#: Tiles per program, one after another (``loss_and_grad``'s steps); each program writes one gradient share.
STEPS = 1
#: Warps per program (Triton's num_warps).
NUM_WARPS = 4
#: The network's matmul precisions and the products they run as: IEEE float32, or TF32 tensor cores.
PRECISION = {"highest": jax.lax.Precision.HIGHEST, "high": jax.lax.Precision.HIGH}
#: The products the kernel runs (``loss_and_grad``'s ``precision``, TrainConfig.net_precision): the two
#: above and "tf32x3", three TF32 products per product (a = a_hi + a_lo, the TF32-exact high part and the rest;
#: a b ~ a_hi b_hi + a_hi b_lo + a_lo b_hi), float32-grade on the tensor cores. One H100, the paper's
#: 10k epochs: 0.52 s, against 0.94 s for XLA at float32 and 0.46 s for this kernel at TF32 in the same
#: run (bench/probes/train_tf32x3_h100.json).
PRODUCTS = (*PRECISION, "tf32x3")
#: The bits of a float32 that TF32 keeps (sign, exponent, 10 of the 23 mantissa bits).
_TF32_MASK = 0xFFFFE000


def padded(n: int) -> int:
    """The padded width of a layer of n units: a power of two, at least LANE."""
    return max(LANE, int(pl.next_power_of_2(int(n))))


def layer_names(net: dict) -> list[str]:
    """The network's dense layers in order (bcjax.model: fc0, fc1, ..., out)."""
    hidden, _ = architecture({"net": net})
    return [f"fc{i}" for i in range(len(hidden))] + ["out"]


def _pad_leaf(path, leaf):
    keys = [getattr(k, "key", None) for k in path]
    if len(keys) < 2 or keys[-1] not in ("kernel", "bias") or not isinstance(keys[-2], str):
        return leaf
    return jnp.pad(leaf, [(0, padded(d) - d) for d in leaf.shape])


def pad_net(tree):
    """Zero-pad every layer's kernel (din, dout) and bias (dout,) in ``tree`` to the kernel's layout.

    ``tree`` is a network's parameters (``params["net"]``) or any tree holding such dicts, e.g. an
    optax Adam state (its mu and nu); other leaves (a step count) are left as they are.
    """
    return jax.tree_util.tree_map_with_path(_pad_leaf, tree)


def unpad_net(tree, like):
    """The inverse of ``pad_net``: every padded leaf cut back to the shape of its twin in ``like``."""
    return jax.tree_util.tree_map(lambda x, ref: x[tuple(slice(0, d) for d in ref.shape)], tree, like)


def prepare(norm: dict, x: jax.Array, q: jax.Array, block: int | None = None):
    """The kernel's data: normalised, padded inputs and outputs and the loss weights.

    The MSE of ``q_mean + q_std * z`` against q over B x 7 entries equals
    sum_j w_j sum_b (z_bj - t_bj)^2 with t = (q - q_mean) / q_std and w_j = q_std_j^2 / (7 B).

    Args:
        norm: The parameters' normalisation (bcjax.model.fit_norm or identity_norm).
        x: Targets (B, 3) [m].
        q: Expert joint angles (B, 7) [rad].
        block: Samples per program (``loss_and_grad``'s tile x steps); by default TILE x STEPS.

    Returns:
        (x_n (Bp, 16), t (Bp, 16), w (16,)), rows padded with zeros to a multiple of ``block``.
    """
    block = TILE * STEPS if block is None else int(block)
    b, d_in = x.shape
    d_out = q.shape[-1]
    bp = -(-b // block) * block
    xn = (x - norm["x_mean"]) / norm["x_std"]
    t = (q - norm["q_mean"]) / norm["q_std"]
    xn = jnp.pad(xn.astype(jnp.float32), ((0, bp - b), (0, padded(d_in) - d_in)))
    t = jnp.pad(t.astype(jnp.float32), ((0, bp - b), (0, padded(d_out) - d_out)))
    w = jnp.pad(jnp.asarray(norm["q_std"], jnp.float32) ** 2 / (d_out * b), (0, padded(d_out) - d_out))
    return xn, t, w


def _kernel(x_ref, t_ref, w_ref, *refs, n_layers: int, n: int, tile: int, steps: int, precision):
    """``steps`` tiles of ``tile`` samples, one after another: forward, the weighted squared error and
    backward of each; writes the program's loss and gradient shares, summed over its tiles."""
    weights, outs = refs[:2 * n_layers], refs[2 * n_layers:]
    loss_ref, grads = outs[0], outs[1:]

    def dot1(a, b, contract, p):
        return jax.lax.dot_general(a, b, (contract, ((), ())), precision=(p, p), preferred_element_type=jnp.float32)

    def dot(a, b, contract):
        if precision != "tf32x3":
            return dot1(a, b, contract, PRECISION[precision])
        (ah, al), (bh, bl) = _split(a), _split(b)
        high = jax.lax.Precision.HIGH
        return dot1(ah, bh, contract, high) + (dot1(ah, bl, contract, high) + dot1(al, bh, contract, high))

    first = pl.program_id(0) * steps  # the program's first tile (read outside the loop: the interpreter's rule)

    def one_tile(j, shares):
        start = j * tile if isinstance(j, int) else pl.multiple_of(j * tile, tile)
        h = x_ref[pl.ds(start, tile), :]
        acts = []
        for i in range(n_layers):
            acts.append(h)
            h = dot(h, weights[2 * i][...], ((1,), (0,))) + weights[2 * i + 1][...][None, :]
            if i < n_layers - 1:
                h = jnp.maximum(h, 0.0)
        rows = (first + j) * tile + jax.lax.broadcasted_iota(jnp.int32, (tile, 1), 0)
        err = jnp.where(rows < n, h - t_ref[pl.ds(start, tile), :], 0.0)
        w = w_ref[...][None, :]
        new = [None] * (1 + 2 * n_layers)
        new[0] = jnp.sum(w * err * err, axis=0)
        g = 2.0 * w * err  # d loss / d output (tile, 16)
        for i in reversed(range(n_layers)):
            new[1 + 2 * i] = dot(acts[i], g, ((0,), (0,)))  # the tile's share: h_in^T g
            new[2 + 2 * i] = jnp.sum(g, axis=0)
            if i > 0:
                g = dot(g, weights[2 * i][...], ((1,), (1,)))  # g W^T
                g = jnp.where(acts[i] > 0.0, g, 0.0)  # ReLU's derivative, 0 at 0 as jax.nn.relu's
        return new if shares is None else [a + b for a, b in zip(shares, new)]

    shares = one_tile(0, None)
    if steps > 1:
        shares = jax.lax.fori_loop(1, steps, one_tile, shares)
    for ref, share in zip(outs, shares):
        ref[...] = share


def _split(a):
    """a = hi + lo: hi keeps TF32's bits of a (exact in TF32), lo the rest (exact in float32)."""
    hi = jax.lax.bitcast_convert_type(jax.lax.bitcast_convert_type(a, jnp.uint32) & jnp.uint32(_TF32_MASK), jnp.float32)
    return hi, a - hi


@functools.partial(jax.jit, static_argnames=("n", "precision", "tile", "steps", "num_warps", "interpret"))
def loss_and_grad(net_p: dict, xn: jax.Array, t: jax.Array, w: jax.Array, *, n: int,
                  precision: str = "highest", tile: int = TILE, steps: int = STEPS, num_warps: int = NUM_WARPS,
                  interpret: bool | None = None):
    """The imitation MSE and its gradient with respect to the padded network, from one kernel.

    Args:
        net_p: The network's parameters in the padded layout (``pad_net``).
        xn, t, w: From ``prepare`` (rows a multiple of ``tile * steps``).
        n: The number of real samples (the rest of the rows are padding).
        precision: "highest" (IEEE float32 products), "high" (TF32) or "tf32x3" (``PRODUCTS``).
        tile: Samples per product, a power of two of at least 16.
        steps: Tiles per program, one after another, their gradient shares summed on chip: the programs
            write ``rows / (tile * steps)`` shares, which XLA then sums.
        num_warps: Warps per program (Triton).
        interpret: Run through Pallas's interpreter; by default wherever the backend is not a GPU.

    Returns:
        (loss, gradient): the scalar loss and a tree like ``net_p``.
    """
    if precision not in PRODUCTS:
        raise ValueError(f"the fused kernel's precision must be one of {PRODUCTS}, got {precision!r}")
    if tile < LANE or tile & (tile - 1):
        raise ValueError(f"tile must be a power of two of at least {LANE}, got {tile}")
    if steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps}")
    if xn.shape[0] % (tile * steps):
        raise ValueError(f"the rows ({xn.shape[0]}) must be a multiple of tile x steps ({tile * steps}): "
                         "prepare(..., block=tile * steps)")
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    names = layer_names(net_p)
    flat = [a for name in names for a in (net_p[name]["kernel"], net_p[name]["bias"])]
    n_programs = xn.shape[0] // (tile * steps)
    full = lambda a: pl.BlockSpec(a.shape, lambda i, nd=a.ndim: (0,) * nd)  # noqa: E731
    rows = pl.BlockSpec((tile * steps, xn.shape[1]), lambda i: (i, 0))
    share = lambda a: pl.BlockSpec((None, *a.shape), lambda i, nd=a.ndim: (i,) + (0,) * nd)  # noqa: E731
    out_shape = [jax.ShapeDtypeStruct((n_programs, t.shape[1]), jnp.float32)]
    out_shape += [jax.ShapeDtypeStruct((n_programs, *a.shape), jnp.float32) for a in flat]
    kwargs = {} if interpret else {"compiler_params": _compiler_params(num_warps)}
    outs = pl.pallas_call(
        functools.partial(_kernel, n_layers=len(names), n=n, tile=tile, steps=steps, precision=precision),
        out_shape=out_shape, grid=(n_programs,),
        in_specs=[rows, rows, full(w)] + [full(a) for a in flat],
        out_specs=[pl.BlockSpec((None, t.shape[1]), lambda i: (i, 0))] + [share(a) for a in flat],
        interpret=interpret, name="bcjax_mlp_grad", **kwargs,
    )(xn, t, w, *flat)
    sums = [o.sum(0) for o in outs]
    grad = {name: {"kernel": sums[1 + 2 * k], "bias": sums[2 + 2 * k]} for k, name in enumerate(names)}
    return sums[0].sum(), grad


def _compiler_params(num_warps: int):
    from jax.experimental.pallas import triton as plgpu

    return plgpu.CompilerParams(num_warps=num_warps, num_stages=1)


def unsupported(cfg, n: int | None = None, n_devices: int = 1) -> str | None:
    """Why a training configuration (bcjax.train.TrainConfig) cannot use the fused kernel, or None.

    The kernel is the paper's loop: the ``mse`` imitation term alone (lambda 0), full batch, on one
    device. ``n`` (training samples), where known, decides whether a batch size is the full batch.
    """
    if cfg.loss != "mse":
        return f"loss {cfg.loss!r} (it computes the mse term)"
    if cfg.lam > 0:
        return "lambda > 0 (the SDE term runs through MJX)"
    if n is not None and 0 < cfg.batch_size < n:
        return f"batch_size {cfg.batch_size} of {n} samples (it is full-batch: --batch-size 0)"
    if n_devices > 1:
        return f"{n_devices} devices (it runs on one)"
    if cfg.net_precision not in PRODUCTS:
        return f"net_precision {cfg.net_precision!r} (it takes {', '.join(PRODUCTS)})"
    return None


def require(cfg, n: int | None = None, n_devices: int = 1) -> None:
    """Raise ValueError, naming the option, where ``unsupported`` finds a reason."""
    if why := unsupported(cfg, n, n_devices):
        raise ValueError(f"net_kernel 'pallas' cannot train with {why}")


__all__ = ["LANE", "TILE", "STEPS", "NUM_WARPS", "PRECISION", "PRODUCTS", "padded", "layer_names", "pad_net", "unpad_net", "prepare",
           "loss_and_grad", "unsupported", "require"]

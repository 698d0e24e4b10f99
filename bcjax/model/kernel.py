"""The imitation term's gradient as one GPU kernel: the MLP's forward and backward pass per tile of samples.

On a GPU the paper's full-batch epoch (9,000 x 64 products, ReLU, MSE, Adam) is a dozen small cuBLAS
calls and their epilogues, each far below the chip's rate, so launches, not arithmetic, set an epoch's time. Here one
Pallas (Triton) kernel runs the whole forward and backward pass of ``steps`` tiles of ``tile`` samples
in one program, keeping its activations on chip, and writes that program's share of the gradient; XLA
sums the shares and applies Adam.

Layout: every width is padded to a power of two of at least 16 (Triton's smallest product), inputs
3 -> 16 and outputs 7 -> 16, with zeros; and all layers, kernels and biases, are packed into one
(n_rows, width) array (``Layout``, ``pack`` / ``unpack``; ``pack_tree`` for an optimizer state). The
kernel writes its gradient share (and its loss share, in a row of its own) in the same layout, so an
epoch is a few launches: this kernel, one sum over the programs, the loss row's select and Adam's
update in a few small fusions, where a tree of one leaf per kernel and bias would take a sum and an
update per leaf, launches that cost about as much as the kernel itself. Entries outside the layers get zero gradient, so Adam
leaves them zero and the real entries follow exactly the unpacked update.

What it computes is ``bcjax.model.loss.imitation_loss("mse", ...)`` and its gradient with respect to the
network's weights, for a network without a log-std head, with the data's normalisation applied
outside (``prepare``). On CPUs (tests) it runs through Pallas's interpreter.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from bcjax._util.errors import InvalidArgumentError
from bcjax.model.network import architecture

#: Triton's smallest product dimension: every padded width is a power of two at least this.
LANE = 16
#: Samples per product (a power of two); the tile's activations stay on chip. The smallest tile (and
#: NUM_WARPS) timed fastest at TF32 and float32 (the probes are in git history, bench/probes/ at 9c08ac5).
#: Likely the larger tiles' live activations spill out of the registers; not profiled.
TILE = 16
#: Tiles per program by precision, one after another (``loss_and_grad``'s steps); each program writes one
#: gradient share. The fastest count per precision for the paper's loop (one model), from timing each
#: (probes in git history, bench/probes/ at 9c08ac5; the chosen rows: ``python -m bcjax.bench train``).
STEPS = {"highest": 1, "high": 2, "tf32x3": 1}
#: The most for many models at once (the kernel under jax.vmap: bcjax.train.sweep; ``steps_for``), where the
#: shares' traffic counts more than a program's latency: more tiles a program write fewer shares. The
#: fastest count per precision for many models, from timing each (the ``seeds_*`` rows of
#: ``python -m bcjax.bench train`` time the chosen ones).
STEPS_MANY = {"highest": 1, "high": 2, "tf32x3": 8}
#: Where a program sums its tiles' shares, by precision (``loss_and_grad``'s accumulate): "registers" (loop
#: carries, stored at the end) or "output" (its output block: each share stored as soon as it is computed
#: and added to by the next tiles). At tf32x3 (three products per product, more live values) the
#: carries spill out of the registers, and storing each share early frees them: the output block timed
#: faster for one model and for many, at every tile count tried. At TF32 and float32 the carries timed
#: faster (probes in git history, bench/probes/ at 9c08ac5).
ACCUMULATE = {"highest": "registers", "high": "registers", "tf32x3": "output"}
#: The values of ``accumulate``.
ACCUMULATIONS = ("registers", "output")
#: Warps per program (Triton's num_warps).
NUM_WARPS = 4
#: The network's matmul precisions and the products they run as: IEEE float32, or TF32 tensor cores.
PRECISION = {"highest": jax.lax.Precision.HIGHEST, "high": jax.lax.Precision.HIGH}
#: The products the kernel runs (``loss_and_grad``'s ``precision``, TrainConfig.net_precision): the two
#: above and "tf32x3", three TF32 products per product (a = a_hi + a_lo, the TF32-exact high part and the rest;
#: a b ~ a_hi b_hi + a_hi b_lo + a_lo b_hi), float32-grade on the tensor cores: float32's accuracy near
#: TF32's speed (rows fused_tf32x3_s, fused_tf32_s and bcjax_s of ``python -m bcjax.bench train``,
#: bench/<device>.md). Triton's own tf32x3 dot (Pallas's
#: jax.lax.DotAlgorithmPreset.TF32_TF32_F32_X3: high parts rounded, the three products chained in one
#: accumulator) timed slower for one model and for many, so the kernel splits the operands itself.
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


class Layout(NamedTuple):
    """Where each layer lives in the packed (n_rows, width) array.

    Attributes:
        dims: Padded widths, input to output, e.g. (16, 64, 64, 64, 16) for the paper's 3-64-64-64-7 net.
        width: The array's columns: the widest layer's output.
        rows: The first row of each layer's kernel (dims[i] rows, dims[i + 1] columns).
        bias_rows: The row of each layer's bias (dims[i + 1] columns).
        loss_row: The gradient's row that carries the loss shares (zero in parameters and gradients).
        n_rows: Rows in all: the kernels, then a block of a power of two rows for the biases and the loss.
    """

    dims: tuple[int, ...]
    width: int
    rows: tuple[int, ...]
    bias_rows: tuple[int, ...]
    loss_row: int
    n_rows: int


@functools.cache
def layout(dims: tuple[int, ...]) -> Layout:
    """The packed layout of a network of padded widths ``dims`` (``net_dims``)."""
    n_layers = len(dims) - 1
    rows = tuple(int(sum(dims[:i])) for i in range(n_layers))
    base = int(sum(dims[:-1]))
    block = int(pl.next_power_of_2(n_layers + 1))
    return Layout(
        tuple(dims), max(dims[1:]), rows, tuple(base + i for i in range(n_layers)), base + n_layers, base + block
    )


def net_dims(net: dict) -> tuple[int, ...]:
    """The padded widths of a network's layers, input to output (its kernels' shapes padded)."""
    names = layer_names(net)
    return tuple(padded(d) for d in [net[names[0]]["kernel"].shape[0]] + [net[k]["kernel"].shape[1] for k in names])


def pack(net: dict) -> jax.Array:
    """A network's parameters as one (n_rows, width) float32 array (``Layout``), zeros elsewhere.

    One array makes an epoch's sums and Adam's update one XLA kernel each, instead of one per leaf.
    """
    lay, names = layout(net_dims(net)), layer_names(net)
    out = jnp.zeros((lay.n_rows, lay.width), jnp.float32)
    for i, name in enumerate(names):
        k, b = net[name]["kernel"], net[name]["bias"]
        out = out.at[lay.rows[i] : lay.rows[i] + k.shape[0], : k.shape[1]].set(k)
        out = out.at[lay.bias_rows[i], : b.shape[0]].set(b)
    return out


def unpack(packed: jax.Array, like: dict) -> dict:
    """The inverse of ``pack``: the layers of ``packed`` cut to the shapes of their twins in ``like``."""
    lay, names = layout(net_dims(like)), layer_names(like)
    out = {}
    for i, name in enumerate(names):
        din, dout = like[name]["kernel"].shape
        out[name] = {"kernel": packed[lay.rows[i] : lay.rows[i] + din, :dout], "bias": packed[lay.bias_rows[i], :dout]}
    return out


def _is_net(x) -> bool:
    return isinstance(x, dict) and "out" in x and isinstance(x["out"], dict) and "kernel" in x["out"]


def pack_tree(tree):
    """``pack`` every network in ``tree`` (a network, or e.g. an optax Adam state holding networks as its
    mu and nu); other leaves (a step count) are left as they are."""
    return jax.tree_util.tree_map(lambda x: pack(x) if _is_net(x) else x, tree, is_leaf=_is_net)


def unpack_tree(tree, like):
    """The inverse of ``pack_tree``: each packed array in ``tree`` unpacked like its network in ``like``."""
    return jax.tree_util.tree_map(lambda ref, x: unpack(x, ref) if _is_net(ref) else x, like, tree, is_leaf=_is_net)


def prepare(norm: dict, x: jax.Array, q: jax.Array, block: int | None = None):
    """The kernel's data: normalised, padded inputs and outputs and the loss weights.

    The MSE of ``q_mean + q_std * z`` against q over B x 7 entries equals
    sum_j w_j sum_b (z_bj - t_bj)^2 with t = (q - q_mean) / q_std and w_j = q_std_j^2 / (7 B).

    Args:
        norm: The parameters' normalisation (bcjax.model.fit_norm or identity_norm).
        x: Targets (B, 3) [m].
        q: Expert joint angles (B, 7) [rad].
        block: Rows are padded to a multiple of this: ``loss_and_grad``'s tile x steps. By default TILE x
            the largest of STEPS and STEPS_MANY, which serves every default.

    Returns:
        (x_n (Bp, 16), t (Bp, 16), w (16,)), rows padded with zeros to a multiple of ``block``.
    """
    block = TILE * max(*STEPS.values(), *STEPS_MANY.values()) if block is None else int(block)
    b, d_in = x.shape
    d_out = q.shape[-1]
    bp = -(-b // block) * block
    xn = (x - norm["x_mean"]) / norm["x_std"]
    t = (q - norm["q_mean"]) / norm["q_std"]
    xn = jnp.pad(xn.astype(jnp.float32), ((0, bp - b), (0, padded(d_in) - d_in)))
    t = jnp.pad(t.astype(jnp.float32), ((0, bp - b), (0, padded(d_out) - d_out)))
    w = jnp.pad(jnp.asarray(norm["q_std"], jnp.float32) ** 2 / (d_out * b), (0, padded(d_out) - d_out))
    return xn, t, w


def _pow2_pieces(lo: int, hi: int) -> list[tuple[int, int]]:
    """[lo, hi) as consecutive ranges of power-of-two lengths (Triton's loads and stores need them)."""
    out = []
    while lo < hi:
        n = 1 << ((hi - lo).bit_length() - 1)
        out.append((lo, lo + n))
        lo += n
    return out


def _store(ref, r0: int, value, width: int):
    """Write ``value`` (rows, cols) at rows r0.. of a (n_rows, width) ref, zeros in the rest of those rows."""
    rows, cols = value.shape
    ref[r0 : r0 + rows, :cols] = value
    for c0, c1 in _pow2_pieces(cols, width):
        ref[r0 : r0 + rows, c0:c1] = jnp.zeros((rows, c1 - c0), jnp.float32)


def _kernel(
    x_ref, t_ref, w_ref, p_ref, g_ref, *, lay: Layout, n: int, tile: int, steps: int, precision, accumulate: str
):
    """``steps`` tiles of ``tile`` samples, one after another: forward, the weighted squared error and
    backward of each; writes the program's gradient shares and loss shares, summed over its tiles, in
    the packed layout (``Layout``; every entry of the program's block is written). The tiles' shares are
    summed in registers (``accumulate`` "registers": loop carries, stored at the end) or in the output
    block ("output": the first tile stores each share as soon as it is computed, the next ones add theirs
    to it; a thread reads back the entries it wrote itself, as load and store share one layout)."""
    dims, n_layers = lay.dims, len(lay.dims) - 1

    def kernel(i):
        return p_ref[lay.rows[i] : lay.rows[i] + dims[i], : dims[i + 1]]

    def bias(i):
        return p_ref[lay.bias_rows[i] : lay.bias_rows[i] + 1, : dims[i + 1]]  # (1, dout)

    def dot1(a, b, contract, p):
        return jax.lax.dot_general(a, b, (contract, ((), ())), precision=(p, p), preferred_element_type=jnp.float32)

    def dot(a, b, contract):
        if precision != "tf32x3":
            return dot1(a, b, contract, PRECISION[precision])
        (ah, al), (bh, bl) = _split(a), _split(b)
        high = jax.lax.Precision.HIGH
        return dot1(ah, bh, contract, high) + (dot1(ah, bl, contract, high) + dot1(al, bh, contract, high))

    first = pl.program_id(0) * steps  # the program's first tile (read outside the loop: the interpreter's rule)
    # where each share goes: the loss row, then each layer's kernel rows and bias row
    share_rows = [lay.loss_row] + [r for i in range(n_layers) for r in (lay.rows[i], lay.bias_rows[i])]

    def one_tile(j, shares):
        new = [None] * len(share_rows)

        def put(k, value):
            if accumulate == "registers":
                new[k] = value
            elif isinstance(j, int):  # the program's first tile
                _store(g_ref, share_rows[k], value, lay.width)
            else:
                r0, (rows, cols) = share_rows[k], value.shape
                g_ref[r0 : r0 + rows, :cols] += value

        start = j * tile if isinstance(j, int) else pl.multiple_of(j * tile, tile)
        h = x_ref[pl.ds(start, tile), :]
        acts = []
        for i in range(n_layers):
            acts.append(h)
            h = dot(h, kernel(i), ((1,), (0,))) + bias(i)
            if i < n_layers - 1:
                h = jnp.maximum(h, 0.0)
        rows = (first + j) * tile + jax.lax.broadcasted_iota(jnp.int32, (tile, 1), 0)
        err = jnp.where(rows < n, h - t_ref[pl.ds(start, tile), :], 0.0)
        w = w_ref[...][None, :]
        put(0, jnp.sum(w * err * err, axis=0, keepdims=True))  # the loss (1, dout)
        g = 2.0 * w * err  # d loss / d output (tile, dout)
        for i in reversed(range(n_layers)):
            put(1 + 2 * i, dot(acts[i], g, ((0,), (0,))))  # the tile's share: h_in^T g
            put(2 + 2 * i, jnp.sum(g, axis=0, keepdims=True))
            if i > 0:
                g = dot(g, kernel(i), ((1,), (1,)))  # g W^T
                g = jnp.where(acts[i] > 0.0, g, 0.0)  # ReLU's derivative, 0 at 0 as jax.nn.relu's
        if accumulate != "registers":
            return shares
        return new if shares is None else [a + b for a, b in zip(shares, new)]

    shares = one_tile(0, None if accumulate == "registers" else ())
    if steps > 1:
        shares = jax.lax.fori_loop(1, steps, one_tile, shares)
    if accumulate == "registers":
        for k, r0 in enumerate(share_rows):
            _store(g_ref, r0, shares[k], lay.width)
    for r0, r1 in _pow2_pieces(lay.loss_row + 1, lay.n_rows):
        g_ref[r0:r1, :] = jnp.zeros((r1 - r0, lay.width), jnp.float32)


def _split(a):
    """a = hi + lo: hi keeps TF32's bits of a (exact in TF32), lo the rest (exact in float32)."""
    hi = jax.lax.bitcast_convert_type(jax.lax.bitcast_convert_type(a, jnp.uint32) & jnp.uint32(_TF32_MASK), jnp.float32)
    return hi, a - hi


@functools.partial(
    jax.jit, static_argnames=("dims", "n", "precision", "tile", "steps", "accumulate", "num_warps", "interpret")
)
def loss_and_grad(
    packed: jax.Array,
    xn: jax.Array,
    t: jax.Array,
    w: jax.Array,
    *,
    dims: tuple[int, ...],
    n: int,
    precision: str = "highest",
    tile: int = TILE,
    steps: int | None = None,
    accumulate: str | None = None,
    num_warps: int = NUM_WARPS,
    interpret: bool | None = None,
):
    """The imitation MSE and its gradient with respect to the packed network, from one kernel.

    Args:
        packed: The network's parameters, packed (``pack``): (n_rows, width) of ``layout(dims)``.
        xn, t, w: From ``prepare`` (rows a multiple of ``tile * steps``).
        dims: The network's padded widths (``net_dims``).
        n: The number of real samples (the rest of the rows are padding).
        precision: "highest" (IEEE float32 products), "high" (TF32) or "tf32x3" (``PRODUCTS``).
        tile: Samples per product, a power of two of at least 16.
        steps: Tiles per program, one after another, their gradient shares summed on chip: the programs
            write ``rows / (tile * steps)`` shares, which XLA then sums. By default STEPS[precision].
        accumulate: Where a program sums its tiles' shares: "registers" or "output" (its output block);
            by default ACCUMULATE[precision].
        num_warps: Warps per program (Triton).
        interpret: Run through Pallas's interpreter; by default wherever the backend is not a GPU.

    Returns:
        (loss, gradient): the scalar loss and the gradient in the packed layout (zeros outside the layers).
    """
    if precision not in PRODUCTS:
        raise InvalidArgumentError(f"the fused kernel's precision must be one of {PRODUCTS}, got {precision!r}")
    if tile < LANE or tile & (tile - 1):
        raise InvalidArgumentError(f"tile must be a power of two of at least {LANE}, got {tile}")
    steps = STEPS[precision] if steps is None else steps
    if steps < 1:
        raise InvalidArgumentError(f"steps must be a positive integer, got {steps}")
    accumulate = ACCUMULATE[precision] if accumulate is None else accumulate
    if accumulate not in ACCUMULATIONS:
        raise InvalidArgumentError(f"accumulate must be one of {ACCUMULATIONS}, got {accumulate!r}")
    if xn.shape[0] % (tile * steps):
        raise InvalidArgumentError(
            f"the rows ({xn.shape[0]}) must be a multiple of tile x steps ({tile * steps}): "
            "prepare(..., block=tile * steps)"
        )
    lay = layout(tuple(dims))
    if packed.shape != (lay.n_rows, lay.width):
        raise InvalidArgumentError(
            f"packed parameters of shape {packed.shape}, the layout of {dims} is {(lay.n_rows, lay.width)}"
        )
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    n_programs = xn.shape[0] // (tile * steps)
    full = lambda a: pl.BlockSpec(a.shape, lambda i, nd=a.ndim: (0,) * nd)  # noqa: E731
    rows = pl.BlockSpec((tile * steps, xn.shape[1]), lambda i: (i, 0))
    kwargs = {} if interpret else {"compiler_params": _compiler_params(num_warps)}
    shares = pl.pallas_call(
        functools.partial(_kernel, lay=lay, n=n, tile=tile, steps=steps, precision=precision, accumulate=accumulate),
        out_shape=jax.ShapeDtypeStruct((n_programs, lay.n_rows, lay.width), jnp.float32),
        grid=(n_programs,),
        in_specs=[rows, rows, full(w), full(packed)],
        out_specs=pl.BlockSpec((None, lay.n_rows, lay.width), lambda i: (i, 0, 0)),
        interpret=interpret,
        name="bcjax_mlp_grad",
        **kwargs,
    )(xn, t, w, packed)
    total = shares.sum(0)  # one reduction for the whole gradient and the loss
    is_loss = jax.lax.broadcasted_iota(jnp.int32, total.shape, 0) == lay.loss_row
    return total[lay.loss_row].sum(), jnp.where(is_loss, 0.0, total)


def _compiler_params(num_warps: int):
    from jax.experimental.pallas import triton as plgpu

    return plgpu.CompilerParams(num_warps=num_warps, num_stages=1)


def steps_for(precision: str, models: int = 1) -> int:
    """Tiles per program at ``precision`` for ``models`` networks trained at once: STEPS for one, and for
    more up to STEPS_MANY, as many as keep the grid no smaller than one model's at STEPS (one model's
    kernel already fills a GPU, about as fast an epoch alone as a model among many; fewer, longer
    programs would leave it idle)."""
    one = STEPS[precision]
    return max(one, min(STEPS_MANY[precision], one * max(int(models), 1)))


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
        raise InvalidArgumentError(f"net_kernel 'pallas' cannot train with {why}")


__all__ = [
    "LANE",
    "TILE",
    "STEPS",
    "STEPS_MANY",
    "ACCUMULATE",
    "ACCUMULATIONS",
    "NUM_WARPS",
    "PRECISION",
    "PRODUCTS",
    "Layout",
    "padded",
    "layer_names",
    "layout",
    "net_dims",
    "pack",
    "unpack",
    "pack_tree",
    "unpack_tree",
    "prepare",
    "loss_and_grad",
    "steps_for",
    "unsupported",
    "require",
]

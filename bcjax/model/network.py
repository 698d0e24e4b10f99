"""The network of the paper: ``ImitationLearningModel`` and the pure policy.

Default architecture 3 -> 64 -> 64 -> 64 -> 7, ReLU, linear output, with
PyTorch's default ``nn.Linear`` initialisation (weights and biases uniform in
+-1/sqrt(fan_in)) as in the paper's code. Optional input/output normalisation
(dataset mean and std) is stored in the parameters, so ``policy(params, x)``
needs nothing else:

    q = clip(q_mean + q_std * net((x - x_mean) / x_std), q_min, q_max)

The clip keeps every commanded configuration inside the joint limits.

The parameters are a dict ``{"net": weights, "norm": Fixed, "limits": Fixed}``. Only the weights
are leaves of the pytree: the normalisation and the limits are ``Fixed`` nodes whose arrays are
static data of the tree, so ``jax.grad(f)(params)``, optax, ``jax.tree_util.tree_leaves`` and
``jax.vmap`` see the network alone, and under ``jax.jit`` the fixed arrays are constants of the
compiled program. ``thaw`` turns them into ordinary array leaves, for a program that must serve many
normalisations without a compile each (the training chunks, the vmapped seed sweep); ``freeze``
turns them back.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from bcjax._util.errors import InvalidArgumentError, InvalidTypeError
from bcjax.robot.chain import N_JOINTS, check_finite, check_last_dim
from bcjax.robot.kinematics import PRECISION


def torch_default_bias(fan_in: int):
    """PyTorch nn.Linear bias init: U(-1/sqrt(fan_in), 1/sqrt(fan_in))."""
    bound = 1.0 / np.sqrt(fan_in)

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


# PyTorch's kaiming_uniform(a=sqrt(5)) equals U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
torch_default_kernel = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


class ImitationLearningModel(nn.Module):
    """MLP from hand position to joint angles (and optionally a log-std head).

    Attributes:
        hidden: Widths of the hidden ReLU layers.
        out: Output size (7 joint angles).
        log_std_head: Also return a per-joint log standard deviation (for the
            Gaussian NLL of the diffusion note).
    """

    hidden: Sequence[int] = (64, 64, 64)
    out: int = N_JOINTS
    log_std_head: bool = False

    @nn.compact
    def __call__(self, x):
        fan_in = x.shape[-1]
        for i, h in enumerate(self.hidden):
            x = nn.Dense(h, kernel_init=torch_default_kernel, bias_init=torch_default_bias(fan_in), name=f"fc{i}")(x)
            x = nn.relu(x)
            fan_in = h
        mean = nn.Dense(self.out, kernel_init=torch_default_kernel, bias_init=torch_default_bias(fan_in), name="out")(x)
        if not self.log_std_head:
            return mean
        log_std = nn.Dense(
            self.out, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.zeros, name="log_std"
        )(x)
        return mean, log_std


def architecture(params) -> tuple[tuple[int, ...], bool]:
    """Hidden widths and whether a log-std head exists, read off the parameters."""
    net = params["net"]
    hidden, i = [], 0
    while f"fc{i}" in net:
        hidden.append(int(net[f"fc{i}"]["kernel"].shape[-1]))
        i += 1
    return tuple(hidden), "log_std" in net


@jax.tree_util.register_pytree_node_class
class Fixed(Mapping[str, np.ndarray]):
    """Named float32 arrays a policy reads but never trains: its normalisation, its joint limits.

    A pytree node with no leaves: the arrays are the node's static (auxiliary) data, compared and
    hashed by value, so a gradient, an optimizer or a vmap over the parameters passes them by, and a
    jitted function taking the parameters compiles once per distinct ``Fixed`` (they are constants
    of its program). Read like a read-only dict: ``fixed["q_min"]`` is a float32 numpy array.
    ``thaw`` makes them leaves again where a program must take them as arguments.
    """

    def __init__(self, arrays: Mapping[str, ArrayLike] | None = None, **named: ArrayLike):
        items = {**(dict(arrays) if arrays is not None else {}), **named}
        out = {}
        for k, v in items.items():
            if isinstance(v, jax.core.Tracer):
                raise InvalidTypeError(
                    f"Fixed[{k!r}] got a traced value: Fixed holds constants (build it outside "
                    "jit, or keep the arrays as leaves with bcjax.model.thaw)"
                )
            a = np.array(v, np.float32)
            a.setflags(write=False)
            out[str(k)] = a
        self._arrays = out
        self._key = tuple((k, a.shape, a.tobytes()) for k, a in sorted(out.items()))

    def __getitem__(self, key: str) -> np.ndarray:
        return self._arrays[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._arrays)

    def __len__(self) -> int:
        return len(self._arrays)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Fixed) and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)

    def __repr__(self) -> str:
        return "Fixed(" + ", ".join(f"{k}{tuple(a.shape)}" for k, a in self._arrays.items()) + ")"

    def replace(self, **named: ArrayLike) -> Fixed:
        """A copy with the named arrays replaced or added."""
        return Fixed({**self._arrays, **named})

    def tree_flatten(self):
        return (), self

    @classmethod
    def tree_unflatten(cls, aux: Fixed, children) -> Fixed:
        del children
        return aux


#: The parts of the parameters that are not trained, and the arrays each holds.
FIXED_PARTS = {"norm": ("x_mean", "x_std", "q_mean", "q_std"), "limits": ("q_min", "q_max")}


def freeze(params: Mapping[str, Any]) -> dict:
    """The parameters with every part but ``"net"`` a ``Fixed`` (outside jit: the values must be concrete).

    Accepts parameters whose normalisation and limits are dicts of arrays (``thaw``'s form, or a
    checkpoint written before ``Fixed`` existed) or already ``Fixed``.
    """
    return {k: v if k == "net" or isinstance(v, Fixed) else Fixed(jax.device_get(dict(v))) for k, v in params.items()}


def thaw(tree: Any) -> Any:
    """``tree`` with every ``Fixed`` node replaced by a plain dict of its arrays, leaves of the pytree.

    For one compiled program that serves many normalisations (bcjax's training chunks, the seed sweep,
    evaluation): its arguments then hold the arrays, not its code. ``jax.grad`` with respect to a
    thawed tree differentiates those arrays too; differentiate ``params["net"]`` alone, or ``freeze``.
    """
    return jax.tree_util.tree_map(
        lambda n: {k: jnp.asarray(a) for k, a in n.items()} if isinstance(n, Fixed) else n,
        tree,
        is_leaf=lambda n: isinstance(n, Fixed),
    )


def init_params(key, hidden=(64, 64, 64), log_std_head=False, norm=None, q_min=None, q_max=None) -> dict:
    """Fresh parameters: {'net': weights, 'norm': Fixed(x_mean, x_std, q_mean, q_std), 'limits': Fixed(q_min, q_max)}.

    Args:
        key: PRNG key of the initialisation.
        hidden: Widths of the hidden layers.
        log_std_head: Also make the log-std head (for the Gaussian NLL).
        norm: Normalisation statistics (``fit_norm``); the identity if None.
        q_min, q_max: Joint limits (7,) [rad] the output is clipped into (``robot.q_min``, ``robot.q_max``).
    """
    if q_min is None or q_max is None:
        raise InvalidArgumentError(
            "init_params needs q_min and q_max, the joint limits (7,) [rad] (robot.q_min, robot.q_max)"
        )
    model = ImitationLearningModel(hidden=tuple(hidden), log_std_head=log_std_head)
    net = model.init(key, jnp.zeros((1, 3)))["params"]
    if norm is None:
        norm = identity_norm()
    return {"net": net, "norm": Fixed(norm), "limits": Fixed(q_min=q_min, q_max=q_max)}


def identity_norm() -> dict:
    return {"x_mean": np.zeros(3), "x_std": np.ones(3), "q_mean": np.zeros(N_JOINTS), "q_std": np.ones(N_JOINTS)}


#: Smallest input scale [m]: an axis with (near-)zero spread (planar data, every z equal) is not
#: blown up by 1/std, so a point 1 mm off the plane stays 0.1 normalised units off it.
X_STD_FLOOR = 0.01
#: Smallest output scale [rad] (a joint that never moves in the data).
Q_STD_FLOOR = 1e-3


def fit_norm(x: np.ndarray, q: np.ndarray) -> dict:
    """Normalisation statistics of a dataset: x (N, 3) [m], q (N, 7) [rad], scales floored."""
    return {
        "x_mean": x.mean(0),
        "x_std": np.maximum(x.std(0), X_STD_FLOOR),
        "q_mean": q.mean(0),
        "q_std": np.maximum(q.std(0), Q_STD_FLOOR),
    }


#: Matrix-product precisions the network may run at (jax.default_matmul_precision names).
NET_PRECISIONS = ("highest", "high", "default")


def apply_net(params, x, precision: str = PRECISION):
    """Unclipped network output: (mean q (..., 7) [rad], log_std (..., 7) or None).

    Args:
        params: From ``init_params``.
        x: Hand-origin targets (..., 3) [m].
        precision: The network's matmul precision: "highest" (full float32,
            the default), or "high" / "default", which on GPUs allow TF32
            (about 1e-3 relative per product; no effect on CPUs).
    """
    if precision not in NET_PRECISIONS:
        raise InvalidArgumentError(f"precision must be one of {NET_PRECISIONS}, got {precision!r}")
    hidden, has_std = architecture(params)
    model = ImitationLearningModel(hidden=hidden, log_std_head=has_std)
    n = params["norm"]
    with jax.default_matmul_precision(precision):  # "highest": no TF32 on GPUs
        z = model.apply({"params": params["net"]}, (x - n["x_mean"]) / n["x_std"])
    if has_std:
        z, log_std = z
        return n["q_mean"] + n["q_std"] * z, log_std + jnp.log(n["q_std"])
    return n["q_mean"] + n["q_std"] * z, None


def policy(params: dict, x: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 7"]:
    """The pure policy: hand-origin targets (..., 3) [m] -> joint angles (..., 7) [rad].

    Outputs are clipped into the joint limits stored with the parameters. Works under jax.jit,
    jax.vmap and jax.grad, in x and in the parameters: the pytree leaves of ``params`` (from
    ``load_policy(path).params``, ``init_params`` or ``bcjax.train``) are the network's weights
    alone, so ``jax.grad(loss)(params)`` returns gradients for the weights and passes the
    normalisation and the limits (``Fixed``, static data) through unchanged; under ``jax.jit`` they
    are constants of the program, one compile per checkpoint. The parameters of ``thaw`` (the
    fixed arrays as leaves) give the same output.

    Args:
        params: {"net": weights, "norm": Fixed or dict, "limits": Fixed or dict}.
        x: Hand-origin targets (..., 3) [m].
    """
    check_last_dim("x", x, 3)
    check_finite("x", x)  # where values are known; under jit the caller's check holds
    q, _ = apply_net(params, jnp.asarray(x, jnp.float32))
    return jnp.clip(q, params["limits"]["q_min"], params["limits"]["q_max"])

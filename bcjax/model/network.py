"""The network of the paper: ``ImitationLearningModel`` and the pure policy.

Default architecture 3 -> 64 -> 64 -> 64 -> 7, ReLU, linear output, with
PyTorch's default ``nn.Linear`` initialisation (weights and biases uniform in
+-1/sqrt(fan_in)) as in the paper's code. Optional input/output normalisation
(dataset mean and std) is stored in the parameters, so ``policy(params, x)``
needs nothing else:

    q = clip(q_mean + q_std * net((x - x_mean) / x_std), q_min, q_max)

The clip keeps every commanded configuration inside the joint limits.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from bcjax.robot.chain import N_JOINTS, check_finite, check_last_dim
from bcjax.robot.kinematics import PRECISION
from bcjax._util.errors import InvalidArgumentError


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
        log_std = nn.Dense(self.out, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.zeros, name="log_std")(x)
        return mean, log_std


def architecture(params) -> tuple[tuple[int, ...], bool]:
    """Hidden widths and whether a log-std head exists, read off the parameters."""
    net = params["net"]
    hidden, i = [], 0
    while f"fc{i}" in net:
        hidden.append(int(net[f"fc{i}"]["kernel"].shape[-1]))
        i += 1
    return tuple(hidden), "log_std" in net


def init_params(key, hidden=(64, 64, 64), log_std_head=False, norm=None, q_min=None, q_max=None) -> dict:
    """Fresh parameters: {'net': ..., 'norm': {x_mean, x_std, q_mean, q_std}, 'limits': {q_min, q_max}}."""
    model = ImitationLearningModel(hidden=tuple(hidden), log_std_head=log_std_head)
    net = model.init(key, jnp.zeros((1, 3)))["params"]
    if norm is None:
        norm = identity_norm()
    limits = {"q_min": jnp.asarray(q_min, jnp.float32), "q_max": jnp.asarray(q_max, jnp.float32)}
    return {"net": net, "norm": {k: jnp.asarray(v, jnp.float32) for k, v in norm.items()}, "limits": limits}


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

    Outputs are clipped into the joint limits stored with the parameters.
    Works under jax.jit, jax.vmap and jax.grad.
    """
    check_last_dim("x", x, 3)
    check_finite("x", x)  # where values are known; under jit the caller's check holds
    q, _ = apply_net(params, jnp.asarray(x, jnp.float32))
    return jnp.clip(q, params["limits"]["q_min"], params["limits"]["q_max"])

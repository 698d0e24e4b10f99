"""The peers a user would pick instead of bcjax, set up on the same model.

* ``pk_chain``: pytorch-kinematics' chain of the Panda (FK and IK peers);
* ``torch_mlp``: the paper's PyTorch network (training peer);
* ``torch_policy``: a bcjax policy's weights in that network (inference peer).

and ``torch_or_reason`` / ``thread_counts``: torch where it is installed and
the thread counts to time its peers at.

Only benchmarks and tests import this module (torch and pytorch-kinematics are
test extras, imported lazily).
"""

from __future__ import annotations

from bcjax.robot.chain import PANDA_XML

_TORCH_DEFAULT_THREADS: list[int] = []


def torch_or_reason(with_pk: bool = False):
    """(torch, None), or (None, reason) where torch (and, with ``with_pk``, pytorch-kinematics) is missing."""
    try:
        if with_pk:
            import pytorch_kinematics  # noqa: F401
        import torch
    except Exception as e:  # ImportError, or a broken install
        what = "pytorch-kinematics" if with_pk else "torch"
        return None, f"{what} unavailable: {type(e).__name__}: {e}"
    if not _TORCH_DEFAULT_THREADS:
        _TORCH_DEFAULT_THREADS.append(torch.get_num_threads())
    return torch, None


def thread_counts(requested: tuple[int, ...] | None) -> tuple[int, ...]:
    """Torch intra-op thread counts to time a peer at: ``requested``, else 1 and torch's default.

    The peers are timed at each count and the fastest is reported: on an
    oversubscribed CPU host torch's OpenMP threads degrade far more than JAX's
    (pytorch-kinematics' IK at torch's default thread count, with other jobs on
    the host, ran far slower, while 1 thread stayed near its quiet-host speed), and
    on a quiet host the default count is usually faster.
    """
    default = _TORCH_DEFAULT_THREADS[0] if _TORCH_DEFAULT_THREADS else 1
    return tuple(int(t) for t in (requested or sorted({1, default})))


#: The pytorch-kinematics link whose origin is bcjax's ee site (the hand origin).
PK_END_LINK = "hand"


def pk_chain(dtype=None, device: str = "cpu"):
    """A pytorch-kinematics serial chain built from assets/panda/panda.xml.

    pytorch-kinematics 0.10.0 keys its ``JOINT_TYPE_MAP`` by mujoco enum
    objects, which no longer compare equal to the numpy ints that mujoco >= 3.x
    returns with numpy 2, so ``build_serial_chain_from_mjcf`` raises
    ``KeyError: np.int32(3)``. We rebind the module's map to the same entries
    keyed by ``int(k)`` before building the chain (a workaround, not a change of
    its kinematics).
    """
    import pytorch_kinematics as pk
    import pytorch_kinematics.mjcf as pk_mjcf
    import torch

    fixed = {int(k): v for k, v in pk_mjcf.JOINT_TYPE_MAP.items()}
    pk_mjcf.JOINT_TYPE_MAP = fixed
    chain = pk.build_serial_chain_from_mjcf(PANDA_XML.read_text(), PK_END_LINK)
    return chain.to(dtype=dtype or torch.float32, device=device)


def torch_mlp(hidden=(64, 64, 64), n_in: int = 3, n_out: int = 7):
    """The paper's network in PyTorch: nn.Sequential of nn.Linear + ReLU, default init.

    PyTorch's default ``nn.Linear`` initialisation (kaiming_uniform(a=sqrt(5))
    weights and U(+-1/sqrt(fan_in)) biases) is what bcjax.model mirrors; seed
    it with ``torch.manual_seed`` first.
    """
    import torch.nn as tnn

    layers, fan_in = [], n_in
    for h in hidden:
        layers += [tnn.Linear(fan_in, h), tnn.ReLU()]
        fan_in = h
    layers.append(tnn.Linear(fan_in, n_out))
    return tnn.Sequential(*layers)


def torch_policy(params, dtype=None, device: str = "cpu"):
    """bcjax's ``policy(params, .)`` as a PyTorch module with the same weights.

    The network of ``params['net']`` copied into ``torch_mlp`` (flax kernels
    are (in, out), torch weights (out, in)), wrapped in the same input/output
    normalisation and the clip into the stored joint limits, so that
    ``module(x)`` computes what ``bcjax.policy(params, x)`` does. Only the
    mean head: a log-std head, if any, is not copied.
    """
    import numpy as np
    import torch
    import torch.nn as tnn

    from bcjax.model.network import architecture

    hidden, _ = architecture(params)
    net = params["net"]
    mlp = torch_mlp(hidden, n_out=int(np.shape(net["out"]["kernel"])[-1]))
    linears = [m for m in mlp if isinstance(m, tnn.Linear)]
    names = [f"fc{i}" for i in range(len(hidden))] + ["out"]
    dtype = dtype or torch.float32

    def t(a):
        return torch.as_tensor(np.array(a, np.float32), dtype=dtype, device=device)

    with torch.no_grad():
        for lin, name in zip(linears, names):
            lin.weight.copy_(t(net[name]["kernel"]).T)
            lin.bias.copy_(t(net[name]["bias"]))

    class TorchPolicy(tnn.Module):
        def __init__(self):
            super().__init__()
            self.mlp = mlp
            for k, v in params["norm"].items():
                self.register_buffer(k, t(v))
            self.register_buffer("q_min", t(params["limits"]["q_min"]))
            self.register_buffer("q_max", t(params["limits"]["q_max"]))

        def forward(self, x):
            z = self.mlp((x - self.x_mean) / self.x_std)
            return torch.clamp(self.q_mean + self.q_std * z, self.q_min, self.q_max)

    return TorchPolicy().to(dtype=dtype, device=device).eval()

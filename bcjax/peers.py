"""The peers a user would pick instead of bcjax, set up on the same model.

Only benchmarks and tests import this module (torch and pytorch-kinematics are
test extras, imported lazily).
"""

from __future__ import annotations

from bcjax.robot import PANDA_XML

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

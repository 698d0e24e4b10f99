"""The recorded-expert generator and the label repair (bcjax.data.expert) against CPU MuJoCo."""

import numpy as np
import pytest
from conftest import PANDA_MD_Q_MAX, PANDA_MD_Q_MIN
from test_ik import mj_site_pose_jac

from bcjax.data import audit, expert
from bcjax.data.dataset import Dataset

#: Small: one partial square and one partial random path of 150 samples each.
CFG = expert.ExpertConfig(n=300, per_path=150, out_of_limit_frac=0.05)


@pytest.fixture(scope="module")
def recorded(robot):
    """(Dataset, info) of expert.record(robot, CFG)."""
    return expert.record(robot, CFG)


def test_targets_in_one_plane_in_path_order():
    """Targets lie exactly at z = 0.5 m and consecutive targets of a path are one spacing (0.5 mm) apart."""
    x, path = expert.targets(CFG)
    assert x.shape == (300, 3) and np.all(x[:, 2] == np.float32(0.5))
    gaps = np.linalg.norm(np.diff(x.astype(np.float64), axis=0), axis=-1)[np.diff(path) == 0]
    assert np.all(np.abs(gaps - CFG.spacing) < 0.2 * CFG.spacing), (gaps.min(), gaps.max())
    assert len(np.unique(path)) == 2


def test_record_reaches_pose_hand_down(robot, mj_model, recorded):
    """Every kept label puts the hand at x within 1e-5 m with R_base_ee the hand-down rotation within 1e-4 (CPU MuJoCo)."""
    ds, info = recorded
    assert info["dropped"] == 0 and len(ds.x) == 300
    pos, rot, _, _ = mj_site_pose_jac(mj_model, ds.q)
    assert np.linalg.norm(pos - ds.x, axis=-1).max() <= 1e-5
    r_down = expert.hand_down_rotation(robot)
    assert np.abs(rot - r_down).max() <= 1e-4
    assert np.abs(rot[:, :, 2] - [0.0, 0.0, -1.0]).max() <= 1e-4  # the hand z axis points down


def test_record_joint7_on_grid_and_out_of_limit_share(robot, recorded):
    """Joint 7 (wrapped) takes grid values only; 5% of the rows carry it 2 pi outside its limit; others in limits."""
    ds, info = recorded
    grid = expert.q7_grid(robot, CFG.n_grid)
    q7 = np.mod(ds.q[:, 6] + np.pi, 2 * np.pi) - np.pi
    assert np.abs(q7[:, None] - grid[None]).min(1).max() <= 1e-5
    out = (ds.q < PANDA_MD_Q_MIN - 1e-6) | (ds.q > PANDA_MD_Q_MAX + 1e-6)
    np.testing.assert_array_equal(np.flatnonzero(out.any(1)), info["out_of_limit"])
    assert len(info["out_of_limit"]) == 15 and not out[:, :6].any()


def test_record_is_first_feasible_on_its_branch(robot, recorded):
    """One grid value below the chosen one, joints 1-6 from the chosen solution do not reach the pose (it was the first)."""
    import jax.numpy as jnp

    ds, info = recorded
    below = info["grid_index"] > 0
    assert below.all()
    q0 = np.asarray(ds.q).copy()  # all rows: the shape record compiled for
    q0[:, 6] = expert.q7_grid(robot, CFG.n_grid)[info["grid_index"] - 1]
    _, err, ang = expert.solve_pose(
        robot,
        jnp.asarray(ds.x),
        expert.hand_down_rotation(robot),
        jnp.asarray(q0),
        jnp.asarray(q0),
        iters=CFG.iters // 4,
        free7=False,
    )
    feasible = (np.asarray(err) <= CFG.tol) & (np.asarray(ang) <= CFG.tol_rot)
    assert not feasible.any()


def test_relabel_is_one_smooth_branch(robot, mj_model, recorded):
    """relabel keeps every target, holds the hand down within 0.1 deg, and removes every switch (> 0.5 rad)."""
    ds, _ = recorded
    new, rep = audit.relabel(robot, ds)
    assert rep["n_out"] == rep["n_in"] == len(ds.x)
    pos, rot, _, _ = mj_site_pose_jac(mj_model, new.q)
    assert np.linalg.norm(pos - new.x, axis=-1).max() <= 1e-4 + 1e-6
    assert np.degrees(np.arccos(np.clip(-rot[:, 2, 2], -1, 1))).max() <= 0.1 + 1e-3
    assert rep["switches_after"] == 0
    assert expert.nn_joint_jumps(new).max() <= 0.05  # 0.5 mm neighbours, smooth labels


def test_expert_config_rejects_bad_values():
    """Non-positive sizes and an out-of-range out_of_limit_frac raise ValueError naming the option."""
    for bad in (dict(n=0), dict(n_grid=-1), dict(spacing=0.0), dict(out_of_limit_frac=1.5)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            expert.ExpertConfig(**bad)
    with pytest.raises(ValueError, match="mode"):
        audit.relabel(None, Dataset(np.zeros((1, 3)), np.zeros((1, 7))), mode="nearest")

"""Dataset inspection (bcjax.data.audit) on datasets with known, planted defects."""

import jax
import numpy as np
import pytest
from conftest import PANDA_MD_Q_MAX, PANDA_MD_Q_MIN, dh_fk

from bcjax.data.audit import format_report, inspect_dataset, nearest_neighbours, wrap_into_limits
from bcjax.data.dataset import Dataset


@pytest.fixture(scope="module")
def planted():
    """60 samples on a 1 mm line at z = 0.5 with DH-table labels, plus planted defects (dict of indices)."""
    rng = np.random.default_rng(0)
    q = rng.uniform(PANDA_MD_Q_MIN, PANDA_MD_Q_MAX, (60, 7)) * 0.3 + np.array([0, 0, 0, -1.5, 0, 1.5, 0]) * 0.7
    q = np.clip(q, PANDA_MD_Q_MIN, PANDA_MD_Q_MAX)
    x = np.stack([0.3 + 0.001 * np.arange(60), np.zeros(60), np.full(60, 0.5)], -1)
    # Labels inconsistent with x on purpose except where fk is checked: replace x by fk for the first 50.
    q = q.astype(np.float32)
    x[:50] = dh_fk(q[:50])
    x[:50, 2] = 0.5  # keeps z constant: fk agreement is then off only in z, measured below
    q[7, 6] += 2 * np.pi  # joint 7 outside its limit, same pose
    q[8, 3] = 0.5  # joint 4 above its upper limit (-0.0698), not fixable by 2 pi
    x[55] = x[54]  # a duplicate with a different label: a contradiction
    x[57] = x[56]
    q[57] = q[56]  # a duplicate with the same label
    return Dataset(x.astype(np.float32), q), {"out": [7, 8], "dup": [54, 55, 56, 57], "contra": [54, 55]}


def test_inspect_finds_planted_defects(robot, planted):
    """Degenerate z, the two out-of-limit rows (one fixable by 2 pi), duplicates and one contradiction are reported."""
    ds, truth = planted
    r = inspect_dataset(ds, robot)
    assert r["n"] == 60
    assert r["degenerate_axes"] == ["z"]
    assert r["out_of_limits"]["first"] == truth["out"]
    assert r["out_of_limits"]["fixable_by_2pi"] == 1
    assert r["out_of_limits"]["per_joint"] == [0, 0, 0, 1, 0, 0, 1]
    assert sorted(r["duplicates"]["first"]) == truth["dup"]
    assert r["contradictions"]["count"] == 1 and r["contradictions"]["first"][0] == truth["contra"]


def test_inspect_fk_agreement_matches_dh(robot, planted):
    """The fk agreement median/max equal |DH fk(q) - x| in mm within 1e-3 mm."""
    ds, _ = planted
    r = inspect_dataset(ds, robot)
    err_mm = np.linalg.norm(dh_fk(ds.q) - ds.x, axis=-1) * 1e3
    assert abs(r["fk_agreement_mm"]["median"] - np.median(err_mm)) < 1e-3
    assert abs(r["fk_agreement_mm"]["max"] - err_mm.max()) < 1e-3


def test_switches_counted_from_neighbours(robot):
    """On a 1 mm line with labels smooth except for a 2 rad step at one place, exactly the two pairs across it are switches."""
    n = 40
    x = np.stack([0.3 + 0.001 * np.arange(n), np.zeros(n), np.full(n, 0.5)], -1).astype(np.float32)
    q = np.tile(np.array([0, -0.5, 0, -2.0, 0, 1.5, 0.0], np.float32), (n, 1))
    q[:, 0] += 0.001 * np.arange(n)
    q[20:, 6] += 2.0  # the branch switch between samples 19 and 20
    r = inspect_dataset(Dataset(x, q), robot)["redundancy_switches"]
    assert r["count"] == 2
    assert sorted(p[0] for p in r["first"]) == [19, 20]
    assert abs(r["nn_dist_median_mm"] - 1.0) < 1e-3


def test_shifted_joint7_is_not_a_switch(robot):
    """A joint-7 label 2 pi outside its limit (the same pose) counts as out of limits, not as a switch."""
    n = 10
    x = np.stack([0.3 + 0.001 * np.arange(n), np.zeros(n), np.full(n, 0.5)], -1).astype(np.float32)
    q = np.tile(np.array([0, -0.5, 0, -2.0, 0, 1.5, -1.6], np.float32), (n, 1))
    q[4, 6] += 2 * np.pi
    r = inspect_dataset(Dataset(x, q), robot)
    assert r["redundancy_switches"]["count"] == 0
    assert r["out_of_limits"]["first"] == [4]


@pytest.mark.parametrize("n", [1, 2])
def test_inspect_tiny_and_constant_datasets(robot, n):
    """One sample, or all samples at the same x, give a report (and its text) without raising."""
    x = np.full((n, 3), 0.4, np.float32)
    q = np.tile(np.asarray(jax.device_get(robot.q_rest)), (n, 1))
    r = inspect_dataset(Dataset(x, q), robot)
    text = format_report(r)
    assert r["degenerate_axes"] == ["x", "y", "z"]
    assert f"samples: {n}" in text and "degenerate axes" in text


def test_format_report_names_findings(robot, planted):
    """The text names the out-of-limit count, the first indices, the degenerate axis and the contradictions."""
    ds, _ = planted
    text = format_report(inspect_dataset(ds, robot))
    assert "outside the joint limits: 2 samples" in text and "[7, 8]" in text
    assert "degenerate axes (constant coordinate): z" in text
    assert "contradictions (same x, different q): 1 groups" in text


def test_wrap_and_nearest_neighbours():
    """wrap_into_limits shifts by 2 pi only where that lands inside; nearest_neighbours matches brute force."""
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    q = np.array([[2 * np.pi + 0.5, 3.0], [0.2, -2 * np.pi - 0.1]])
    np.testing.assert_allclose(wrap_into_limits(q, lo, hi), [[0.5, 3.0], [0.2, -0.1]], atol=1e-12)
    x = np.random.default_rng(1).uniform(size=(50, 3))
    nn, d = nearest_neighbours(x)
    full = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.diag(np.full(50, np.inf))
    np.testing.assert_array_equal(nn, full.argmin(1))
    np.testing.assert_allclose(d, full.min(1))


def test_prepare_for_training_repairs_switches_and_limits(robot):
    """A hand-down line whose joint 7 jumps by 2 rad halfway (plus one 2 pi shift) is wrapped, re-solved and logged."""
    import bcjax
    from bcjax.data.audit import infer_tool_axis, prepare_for_training

    n = 40
    i = np.arange(n)
    # Gaps grow along the line, so each sample's nearest neighbour is the one before it (no ties).
    x = np.stack([0.35 + 0.001 * i + 2e-5 * i**2, np.full(n, 0.05), np.full(n, 0.5)], -1).astype(np.float32)
    res = bcjax.ik_jit(robot, x, restarts=0, tool_axis=(0.0, 0.0, -1.0))  # relabel's own options: one compile
    assert np.asarray(res.converged).all()
    q = np.asarray(res.q).copy()
    assert np.all(q[:, 6] + 2.0 < PANDA_MD_Q_MAX[6])
    q[n // 2 :, 6] += 2.0  # the hand turns about its own axis: same x, same axis, another branch
    q[3, 6] += 2 * np.pi
    assert infer_tool_axis(robot, q) == (0.0, 0.0, -1.0)
    ds, over, notes = prepare_for_training(Dataset(x, q), robot)
    text = "\n".join(notes)
    assert "1 labels outside the joint limits (first at [3])" in text and "1 shifted by 2 pi" in text
    assert "re-solved onto one IK branch (hand z axis held along (0.0, 0.0, -1.0))" in text
    assert "degenerate input axes ['y', 'z']" in text
    assert over == {"loss": "task", "task_weight": 100.0}
    assert len(ds.x) == n and np.abs(np.diff(ds.q, axis=0)).max() <= 0.02
    np.testing.assert_allclose(ds.q, np.asarray(res.q), atol=1e-6)  # the consistent branch itself


def test_prepare_for_training_leaves_clean_data(robot):
    """Clean labels (in limits, smooth) are passed through unchanged with the default loss."""
    from bcjax.data.audit import prepare_for_training

    n = 20
    x = np.stack([0.3 + 0.001 * np.arange(n), 0.001 * np.arange(n), 0.4 + 0.001 * np.arange(n)], -1).astype(np.float32)
    q = np.tile(np.asarray(robot.q_rest), (n, 1)).astype(np.float32)
    q[:, 0] += 0.001 * np.arange(n)
    ds, over, notes = prepare_for_training(Dataset(x, q), robot)
    assert over == {} and notes == ["labels in limits, no redundancy switches: trained as given"]
    np.testing.assert_array_equal(ds.q, q)

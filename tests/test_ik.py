"""Position IK (bcjax.ik / bcjax.ik_jit) against forward kinematics and numpy.

Every ik_jit call here uses the default options so that the solver compiles
once per target shape; the reachable, line and unreachable targets share one
batch (and so one compile) through the ``solved`` fixture.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PANDA_MD_Q_MAX, PANDA_MD_Q_MIN, dh_fk

import bcjax
from bcjax.ik import inv3
from bcjax.robot import sample_q

TOL = 1e-4  # m, ik's default tol
N_REACH = 300
#: 20 cm straight lines inside x 0.2..0.6, y -0.3..0.3, z 0.3..0.7, 21 points at 1 cm.
LINES = [
    ((0.30, -0.10, 0.40), (1.0, 1.0, 1.0)),
    ((0.40, -0.10, 0.50), (0.0, 1.0, 0.0)),
    ((0.40, 0.00, 0.35), (0.0, 0.0, 1.0)),
    ((0.60, 0.30, 0.70), (-1.0, -1.0, -1.0)),
]
UNREACHABLE = np.array([[2.0, 0.0, 0.5], [0.0, 0.0, 2.0], [-1.5, 1.5, 0.3]])
#: Largest joint change between neighbouring 1 cm line targets [rad]; measured 0.042 on LINES.
MAX_JUMP = 0.1


def _line(p0, direction):
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    return np.asarray(p0) + np.arange(21)[:, None] * 0.01 * d


@pytest.fixture(scope="module")
def targets(robot, fk_jit):
    """Reachable (fk of 300 sample_q), line and unreachable targets, float32, with slices."""
    q_true = sample_q(robot, jax.random.PRNGKey(7), (N_REACH,))
    reach = np.asarray(fk_jit(robot, q_true))
    lines = np.concatenate([_line(p0, d) for p0, d in LINES])
    x = np.concatenate([reach, lines, UNREACHABLE]).astype(np.float32)
    n_lines = len(lines)
    return {
        "x": x,
        "reach": slice(0, N_REACH),
        "lines": slice(N_REACH, N_REACH + n_lines),
        "unreachable": slice(N_REACH + n_lines, len(x)),
    }


@pytest.fixture(scope="module")
def solved(robot, targets):
    """bcjax.ik_jit with default options on all targets, as numpy arrays."""
    res = bcjax.ik_jit(robot, targets["x"])
    return jax.tree.map(np.asarray, res)


def test_ik_round_trip(robot, fk_jit, targets, solved):
    """>= 99% of fk(random in-limit q) targets converge, each converged fk(q) within 1e-4 m (also by the DH table)."""
    s = targets["reach"]
    x, q, conv = targets["x"][s], solved.q[s], solved.converged[s]
    assert conv.mean() >= 0.99, f"only {conv.mean():.3f} converged"
    dist = np.linalg.norm(np.asarray(fk_jit(robot, jnp.asarray(solved.q)))[s] - x, axis=-1)
    assert dist[conv].max() <= TOL
    # Independent check: float64 DH positions of the returned q (float32 fk rounding ~1e-7 m).
    dist_dh = np.linalg.norm(dh_fk(q) - x, axis=-1)
    assert dist_dh[conv].max() <= TOL + 1e-6


def test_ik_err_is_recomputed_distance(robot, fk_jit, targets, solved):
    """res.err equals |fk(res.q) - x| within 1e-6 m and converged == (err <= tol) for every target."""
    dist = np.linalg.norm(np.asarray(fk_jit(robot, jnp.asarray(solved.q))) - targets["x"], axis=-1)
    np.testing.assert_allclose(solved.err, dist, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(solved.converged, solved.err <= TOL)


def test_ik_joint_limits(robot, solved):
    """Every returned q (reachable, line and unreachable targets) lies inside the joint limits."""
    q = solved.q
    assert np.isfinite(q).all()
    assert (q >= np.asarray(robot.q_min)).all() and (q <= np.asarray(robot.q_max)).all()
    assert (q >= PANDA_MD_Q_MIN - 1e-6).all() and (q <= PANDA_MD_Q_MAX + 1e-6).all()


def test_ik_continuity_along_lines(targets, solved):
    """Along 20 cm lines at 1 cm spacing, independent solves converge and neighbours differ by < 0.1 rad."""
    s = targets["lines"]
    q = solved.q[s].reshape(len(LINES), 21, 7)
    assert solved.converged[s].all()
    jumps = np.abs(np.diff(q, axis=1)).max(axis=(1, 2))
    assert jumps.max() < MAX_JUMP, f"largest neighbour joint change per line: {jumps}"


def test_ik_unreachable(robot, fk_jit, targets, solved):
    """Unreachable targets: converged False, and the arm stretched toward them: err within 5 mm of the
    closest of 200k random configurations (an independent estimate of the attainable distance), far
    below the seed's distance."""
    s = targets["unreachable"]
    x = targets["x"][s]
    assert not solved.converged[s].any()
    assert np.isfinite(solved.q[s]).all() and np.isfinite(solved.err[s]).all()
    q = sample_q(robot, jax.random.PRNGKey(11), (200_000,))
    hand = np.asarray(fk_jit(robot, q))
    best = np.array([np.linalg.norm(hand - xi, axis=-1).min() for xi in x])
    seed = np.linalg.norm(np.asarray(fk_jit(robot, robot.q_rest)) - x, axis=-1)
    assert (solved.err[s] <= best + 5e-3).all(), (solved.err[s], best)
    assert (solved.err[s] < seed - 0.2).all(), (solved.err[s], seed)


def test_ik_consistent_branch_is_batch_independent(robot, targets):
    """Without restarts each target's solution does not depend on the rest of the batch: a permuted
    batch gives the same q per target (1e-6 rad)."""
    x = targets["x"][: N_REACH]
    perm = np.random.default_rng(0).permutation(len(x))
    a = bcjax.ik_jit(robot, x, restarts=0)
    b = bcjax.ik_jit(robot, x[perm], restarts=0)
    np.testing.assert_allclose(np.asarray(b.q), np.asarray(a.q)[perm], atol=1e-6, rtol=0)
    np.testing.assert_allclose(np.asarray(b.err), np.asarray(a.err)[perm], atol=1e-7, rtol=0)


def test_ik_q_init_and_null_space_pull(robot, fk_jit):
    """q_init picks the branch (without the pull, a seed near a solution stays near it), and the null-space pull moves the
    redundant joints toward q_rest without moving the hand: with k_null 0 the posture stays further from it."""
    q_true = np.asarray(robot.q_rest) + np.array([0.3, 0.2, -0.4, 0.3, 0.5, -0.2, 0.6], np.float32)
    x = np.asarray(fk_jit(robot, q_true))
    near = bcjax.ik(robot, x, q_init=q_true + 0.01, restarts=0, k_null=0.0)
    assert float(near.err) < 1e-4 and np.abs(np.asarray(near.q) - q_true).max() < 0.05
    q_rest = np.asarray(robot.q_rest)
    pulled = bcjax.ik(robot, x, q_init=q_true, restarts=0, iters=200, k_null=0.2)
    free = bcjax.ik(robot, x, q_init=q_true, restarts=0, iters=200, k_null=0.0)
    assert float(pulled.err) < 1e-4 and float(free.err) < 1e-4
    d_pulled = np.linalg.norm(np.asarray(pulled.q) - q_rest)
    d_free = np.linalg.norm(np.asarray(free.q) - q_rest)
    assert d_pulled < d_free - 0.1, (d_pulled, d_free)
    other_rest = q_rest + np.array([0, 0, 0.5, 0, -0.5, 0, 0.5], np.float32)
    toward = bcjax.ik(robot, x, q_init=q_true, q_rest=other_rest, restarts=0, iters=200)
    assert np.linalg.norm(np.asarray(toward.q) - other_rest) < np.linalg.norm(np.asarray(pulled.q) - other_rest)


def _with_bad(x, index, value):
    x = np.array(x, np.float32)
    x[index] = value
    return x


@pytest.mark.parametrize("ik_fn", [bcjax.ik, bcjax.ik_jit], ids=["ik", "ik_jit"])
@pytest.mark.parametrize(
    "case",
    # Shapes (366, 3), (2, 3, 3) and (3,) are the ones the other tests compile,
    # so a failing ik_jit case costs no extra compile.
    [
        ("N", (123, 0), np.nan, "(123,)"),
        ("N", (365, 2), np.inf, "(365,)"),
        ("AxB", (1, 2, 1), -np.inf, "(1, 2)"),
        ("scalar", (0,), np.nan, "()"),
    ],
    ids=["nan-N", "inf-N", "neg-inf-AxB", "nan-scalar"],
)
def test_ik_non_finite_target_raises(robot, targets, ik_fn, case):
    """A NaN or inf target raises ValueError naming its batch index."""
    shape, where, value, index = case
    x = targets["x"]
    x = {"N": x, "AxB": x[:6].reshape(2, 3, 3), "scalar": x[0]}[shape]
    with pytest.raises(ValueError, match="non-finite.*" + re.escape(f"index {index}")):
        ik_fn(robot, _with_bad(x, where, value))


@pytest.mark.parametrize("ik_fn", [bcjax.ik, bcjax.ik_jit], ids=["ik", "ik_jit"])
@pytest.mark.parametrize("shape", [(2,), (4,), (5, 2), ()], ids=["2", "4", "5x2", "scalar"])
def test_ik_wrong_last_dim_raises(robot, ik_fn, shape):
    """x_target whose last dim is not 3 raises ValueError mentioning '(..., 3)'."""
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        ik_fn(robot, np.full(shape, 0.4, np.float32))


@pytest.mark.parametrize("batch", [(), (2, 3)], ids=["scalar", "AxB"])
def test_ik_batch_shapes(robot, targets, solved, batch):
    """ik_jit maps targets batch + (3,) to q batch + (7,), err/converged batch, equal to the flat solve."""
    n = int(np.prod(batch, dtype=int))
    x = targets["x"][:n].reshape(batch + (3,))
    res = bcjax.ik_jit(robot, x)
    assert res.q.shape == batch + (7,) and res.err.shape == batch and res.converged.shape == batch
    assert res.converged.dtype == bool
    np.testing.assert_allclose(np.asarray(res.q).reshape(n, 7), solved.q[:n], rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(res.err).reshape(n), solved.err[:n], rtol=0, atol=1e-6)


def test_ik_under_user_jit(robot, targets, solved):
    """bcjax.ik inside a user's jax.jit gives the same q as ik_jit within 1e-5 rad."""
    f = jax.jit(lambda r, x: bcjax.ik(r, x))
    res = f(robot, jnp.asarray(targets["x"][:6]))
    np.testing.assert_allclose(np.asarray(res.q), solved.q[:6], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(res.converged), solved.converged[:6])


def test_inv3_matches_numpy():
    """inv3 equals numpy.linalg.inv (float64) on 500 random well-conditioned 3x3 matrices within 1e-5."""
    rng = np.random.default_rng(3)
    a = rng.normal(size=(2000, 3, 3))
    a = a[np.linalg.cond(a) < 10][:500]
    assert len(a) == 500
    got = np.asarray(jax.jit(jax.vmap(inv3))(jnp.asarray(a, jnp.float32)))
    ref = np.linalg.inv(a.astype(np.float32).astype(np.float64))
    # Entries of these inverses are O(1); float32 error is ~cond * 6e-8.
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)


def test_ik_jit_compacted_restarts_equal_pure_ik(robot):
    """ik_jit (restarts on the unconverged subset only) equals the pure ik element for element."""
    q_true = bcjax.robot.sample_q(robot, jax.random.PRNGKey(11), (64,))
    x = np.array(bcjax.fk(robot, q_true))
    x[:4] = [[2.0, 0.0, 0.5], [0.0, 0.0, 2.0], [0.05, 0.0, 0.1], [-0.6, -0.6, 0.1]]  # force restarts
    a = bcjax.ik_jit(robot, x)
    b = jax.jit(lambda x: bcjax.ik(robot, x))(x)
    assert not bool(np.asarray(a.converged)[:2].any())
    np.testing.assert_allclose(np.asarray(a.q), np.asarray(b.q), atol=1e-5)
    np.testing.assert_allclose(np.asarray(a.err), np.asarray(b.err), atol=1e-6)

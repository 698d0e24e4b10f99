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
from bcjax.ik_solver.solve import inv3
from bcjax.robot.chain import sample_q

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
    x = targets["x"][:N_REACH]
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


@pytest.mark.parametrize("chunk", [None, 24], ids=["whole", "chunks_of_24"])
def test_ik_jit_compacted_restarts_equal_pure_ik(robot, chunk, monkeypatch):
    """ik_jit (restarts on the unconverged subset only) equals the pure ik element for element, also where its
    phases run in chunks (lax.map: two chunks of 24 and a third padded from 16, for the first phase and the restarts)."""
    import importlib

    if chunk is not None:
        monkeypatch.setattr(importlib.import_module("bcjax.ik_solver.solve"), "CPU_CHUNK", chunk)
    q_true = bcjax.robot.sample_q(robot, jax.random.PRNGKey(11), (64,))
    x = np.array(bcjax.fk(robot, q_true))
    x[:4] = [[2.0, 0.0, 0.5], [0.0, 0.0, 2.0], [0.05, 0.0, 0.1], [-0.6, -0.6, 0.1]]  # force restarts
    a = bcjax.ik_jit(robot, x)
    b = jax.jit(lambda x: bcjax.ik(robot, x))(x)
    assert not bool(np.asarray(a.converged)[:2].any())
    conv = np.asarray(b.converged)
    np.testing.assert_array_equal(np.asarray(a.converged), conv)
    # Converged targets: the same solution. Targets out of reach (rows 1 and 3 here): the iterate is
    # still creeping along the reach boundary when the iterations end, so two differently fused
    # programs differ there by ~1e-3 rad in q but by < 0.1 mm in the distance reached.
    np.testing.assert_allclose(np.asarray(a.q)[conv], np.asarray(b.q)[conv], atol=1e-5)
    np.testing.assert_allclose(np.asarray(a.err)[conv], np.asarray(b.err)[conv], atol=1e-6)
    np.testing.assert_allclose(np.asarray(a.err)[~conv], np.asarray(b.err)[~conv], atol=1e-4)


@pytest.mark.parametrize("share", [0.25, 0.05], ids=["compacted", "whole_chunk"])
def test_dls_step_chunk_equals_dls_step(robot, share, monkeypatch):
    """The chunk step (re-solve on the compacted blocked targets, or on the whole chunk where more than
    BLOCKED_SHARE are blocked) equals dls_step element for element, blocked targets included."""
    import importlib

    ik_mod = importlib.import_module("bcjax.ik_solver.solve")
    monkeypatch.setattr(ik_mod, "BLOCKED_SHARE", share)
    q = np.array(bcjax.robot.sample_q(robot, jax.random.PRNGKey(12), (40,)))
    for i in range(20):  # two joints at a limit: blocked where the step pushes them past it
        for j in (i % 7, (i + 3) % 7):
            q[i, j] = np.asarray(robot.q_max if (i + j) % 2 else robot.q_min)[j]
    x = np.array(bcjax.fk(robot, bcjax.robot.sample_q(robot, jax.random.PRNGKey(13), (40,))))
    o = ik_mod.options()
    args = (robot.q_rest, o.k_null, o.lam_min, o.max_step)
    got, dist = jax.jit(lambda q, x: ik_mod._dls_step_chunk(robot, q, x, *args))(q, x)
    want, want_dist = jax.jit(
        jax.vmap(
            lambda qi, xi: ik_mod.dls_step(
                robot, qi, xi, robot.q_rest, k_null=o.k_null, lam_min=o.lam_min, max_step=o.max_step
            )
        )
    )(q, x)
    free = jax.vmap(
        lambda qi, xi: ik_mod._dls_dq(
            *ik_mod._position_task(robot, qi, xi, o.lam_min)[:3], jnp.ones(7), qi, robot.q_rest, o.k_null, o.lam_min
        )
    )(q, x)
    n_blocked = int(np.asarray(ik_mod._blocked(robot, q, free)).any(-1).sum())
    assert 0.05 * len(q) < n_blocked <= 0.25 * len(q)  # so the two params take the two paths
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-6)
    np.testing.assert_allclose(np.asarray(dist), np.asarray(want_dist), atol=1e-7)


# --- Tool axis held (IKOptions.tool_axis), refine, and the small solvers ------------------

DOWN = (0.0, 0.0, -1.0)
TOL_TILT = np.radians(0.1)  # rad, ik's default tol_tilt
#: A 1 mm line in the interior of the workspace box, 100 points.
LINE_MM = np.asarray((0.35, -0.15, 0.45)) + np.arange(100)[:, None] * 0.001 * np.array([1.0, 2.0, 1.0]) / np.sqrt(6.0)


def mj_site_pose_jac(m, q, site="ee"):
    """CPU MuJoCo (float64): site positions (N, 3), rotations (N, 3, 3), jacp and jacr (N, 3, 7)."""
    import mujoco

    d = mujoco.MjData(m)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    n = len(q)
    pos, rot, jp, jr = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3, 7)), np.empty((n, 3, 7))
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for i, qi in enumerate(np.asarray(q, np.float64)):
        d.qpos[:] = qi
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jacp, jacr, sid)
        pos[i], rot[i] = d.site_xpos[sid], d.site_xmat[sid].reshape(3, 3)
        jp[i], jr[i] = jacp[:, :7], jacr[:, :7]
    return pos, rot, jp, jr


@pytest.fixture(scope="module")
def held(robot):
    """ik_jit with tool_axis DOWN on 300 uniform box targets plus LINE_MM, as numpy (one compile)."""
    rng = np.random.default_rng(3)
    box = rng.uniform((0.2, -0.3, 0.3), (0.6, 0.3, 0.7), (300, 3))
    x = np.concatenate([box, LINE_MM]).astype(np.float32)
    res = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, tool_axis=DOWN))
    return {"x": x, "res": res, "box": slice(0, 300), "line": slice(300, 400)}


def test_fk_jac_pose_matches_mj_jac_site(robot, mj_model, q_samples):
    """fk_jac_pose's position, rotation, jacp and jacr match CPU MuJoCo's mj_jacSite within 2e-5."""
    q = q_samples[:50]
    x, rot, jp, jr = jax.tree.map(np.asarray, jax.jit(bcjax.robot.fk_jac_pose)(robot, q))
    pos_ref, rot_ref, jp_ref, jr_ref = mj_site_pose_jac(mj_model, q)
    np.testing.assert_allclose(x, pos_ref, atol=2e-6)
    np.testing.assert_allclose(rot, rot_ref, atol=2e-5)
    np.testing.assert_allclose(jp, jp_ref, atol=2e-5)
    np.testing.assert_allclose(jr, jr_ref, atol=2e-5)


def test_axis_task_jacobian_matches_finite_differences(robot, mj_model, q_samples):
    """axis_task's 5x7 Jacobian equals float64 central differences of its residual on CPU MuJoCo (atol 2e-5)."""
    from bcjax.ik_solver.solve import axis_basis, axis_task

    basis, scale, h = axis_basis(DOWN), 0.1, 1e-6
    x_t = np.zeros(3, np.float32)

    def residual(q):  # the same rows, from MuJoCo in float64
        pos, rot, _, _ = mj_site_pose_jac(mj_model, q[None])
        return np.concatenate([x_t - pos[0], -scale * basis.T @ rot[0][:, 2]])

    task = jax.jit(lambda q: axis_task(robot, q, x_t, DOWN, scale)[:2])
    for q in q_samples[:10].astype(np.float64):
        e, jac = (np.asarray(a) for a in task(q.astype(np.float32)))
        fd = np.stack(
            [(residual(q + h * np.eye(7)[i]) - residual(q - h * np.eye(7)[i])) / (2 * h) for i in range(7)], -1
        )
        np.testing.assert_allclose(e, residual(q), atol=2e-6)
        np.testing.assert_allclose(jac, -fd, atol=2e-5)  # J is d fk / dq; the residual is its negative


def test_ik_tool_axis_round_trip(robot, mj_model, held):
    """>= 99% of box targets converge with the hand down; converged ones within 0.1 mm and 0.1 deg by CPU MuJoCo, in limits."""
    res, s = held["res"], held["box"]
    conv = res.converged[s]
    assert conv.mean() >= 0.99, f"only {conv.mean():.3f} converged"
    pos, rot, _, _ = mj_site_pose_jac(mj_model, res.q[s])
    tilt_ref = np.arccos(np.clip(-rot[:, 2, 2], -1.0, 1.0))  # angle of the hand z column from (0, 0, -1)
    assert np.linalg.norm(pos - held["x"][s], axis=-1)[conv].max() <= TOL + 1e-6
    assert tilt_ref[conv].max() <= TOL_TILT + 1e-5
    np.testing.assert_allclose(res.tilt[s], tilt_ref, atol=1e-4)
    assert np.all(res.q >= PANDA_MD_Q_MIN - 1e-6) and np.all(res.q <= PANDA_MD_Q_MAX + 1e-6)
    np.testing.assert_array_equal(res.converged, (res.err <= TOL) & (res.tilt <= TOL_TILT))


def test_ik_tool_axis_continuity_1mm(held):
    """Hand-down labels along a 1 mm-spaced interior line change by at most 0.01 rad per step."""
    res, s = held["res"], held["line"]
    assert res.converged[s].all()
    assert np.abs(np.diff(res.q[s], axis=0)).max() <= 0.01


def test_ik_position_only_has_no_tilt(solved):
    """Position-only IK (the default) reports tilt None."""
    assert solved.tilt is None


@pytest.mark.parametrize("axis", [(0.0, 0.0, 0.0), (1.0, 0.0), (np.nan, 0.0, 1.0), "down"])
def test_ik_bad_tool_axis_raises(robot, axis):
    """A zero, short, non-finite or non-numeric tool_axis raises ValueError naming tool_axis."""
    with pytest.raises(ValueError, match="tool_axis"):
        bcjax.ik(robot, np.zeros((1, 3), np.float32) + 0.4, tool_axis=axis)


def test_spd_solve_matches_numpy():
    """spd_solve equals numpy.linalg.solve on random 5x5 and 6x6 SPD systems within 1e-4 relative."""
    from bcjax.ik_solver.solve import spd_solve

    rng = np.random.default_rng(0)
    for n in (5, 6):
        a = rng.normal(size=(n, n))
        a = a @ a.T + 0.1 * np.eye(n)
        b = rng.normal(size=n)
        np.testing.assert_allclose(
            np.asarray(spd_solve(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32))),
            np.linalg.solve(a, b),
            rtol=1e-4,
            atol=1e-4 * np.abs(np.linalg.solve(a, b)).max(),
        )


@pytest.fixture(scope="module")
def refine_case(robot, held):
    """(x, guess): converged IK solutions of box targets moved so that fk is 2 mm off (first order)."""
    s = held["box"]
    ok = held["res"].converged[s]
    x, q = held["x"][s][ok][:128], held["res"].q[s][ok][:128]
    _, jac = jax.jit(bcjax.fk_jac)(robot, q)
    dq = np.random.default_rng(1).normal(size=q.shape).astype(np.float32)
    dx = np.einsum("nij,nj->ni", np.asarray(jac), dq)
    return x, q + dq * (0.002 / np.linalg.norm(dx, axis=-1))[:, None]


def test_refine_converges_quadratically(robot, fk_jit, refine_case):
    """From ~2 mm off, refine's error falls below 5e-5 m after 1 step and below 2e-6 m after 2 (quadratic)."""
    x, guess = refine_case
    ref = jax.jit(bcjax.refine, static_argnames="steps")
    errs = [np.linalg.norm(np.asarray(fk_jit(robot, guess)) - x, axis=-1)]
    errs += [np.linalg.norm(np.asarray(fk_jit(robot, ref(robot, x, guess, steps=k))) - x, axis=-1) for k in (1, 2)]
    assert 1.5e-3 < np.median(errs[0]) < 3e-3
    assert errs[1].max() <= 5e-5, errs[1].max()
    assert errs[2].max() <= 2e-6, errs[2].max()


def test_refine_stays_in_limits_and_is_pure(robot, refine_case):
    """refine clips an out-of-limit guess into the limits, and d fk(refine(x)) / dx by reverse mode is the identity."""
    x, guess = refine_case
    far = guess[:8].copy()
    far[:, 6] += 2 * np.pi  # joint 7 beyond its limit, as in recorded files
    ref = jax.jit(lambda x, q: bcjax.refine(robot, x, q, steps=2))
    q = np.asarray(ref(x[:8], far))
    assert np.all(q >= PANDA_MD_Q_MIN - 1e-6) and np.all(q <= PANDA_MD_Q_MAX + 1e-6)
    # Reverse mode: d fk(refine(x, q0)) / dx is the identity where refine has converged.
    jac = jax.jit(jax.jacrev(lambda xi: bcjax.fk(robot, bcjax.refine(robot, xi, guess[0], steps=2))))(jnp.asarray(x[0]))
    np.testing.assert_allclose(np.asarray(jac), np.eye(3), atol=2e-2)


def test_refine_gradient_at_a_solution_is_the_null_space_projector(robot, held):
    """At an exact solution (x = fk(q0), error exactly 0), d refine(x, q0) / d q0 is finite and equals
    I - J^T (J J^T)^-1 J (numpy float64), to 1e-3: refine passes on only the motion that keeps the hand."""
    s = held["box"]
    q0 = jnp.asarray(held["res"].q[s][held["res"].converged[s]][:4])
    x = jax.jit(bcjax.fk)(robot, q0)  # the same float32 fk that refine evaluates: its error is exactly 0
    jac_q = jax.jit(jax.vmap(jax.jacrev(lambda xi, qi: bcjax.refine(robot, xi, qi, steps=2), argnums=1)))(x, q0)
    _, jac = jax.jit(bcjax.fk_jac)(robot, q0)
    for jq, j in zip(np.asarray(jac_q, np.float64), np.asarray(jac, np.float64)):
        proj = np.eye(7) - j.T @ np.linalg.solve(j @ j.T, j)
        assert np.isfinite(jq).all()
        np.testing.assert_allclose(jq, proj, atol=1e-3)


def test_refine_bad_steps_raises(robot):
    """A negative or non-integer steps raises ValueError naming steps."""
    for steps in (-1, 1.5, True):
        with pytest.raises(ValueError, match="steps"):
            bcjax.refine(robot, np.full(3, 0.4, np.float32), bcjax.Q_READY, steps=steps)


def test_tool_tilt_matches_mujoco(robot, mj_model, q_samples):
    """tool_tilt equals the angle of CPU MuJoCo's site z column from (0, 0, -1) within 1e-4 rad; ORIENTATIONS['down'] is that axis."""
    from bcjax.ik_solver.solve import ORIENTATIONS, tool_tilt

    q = q_samples[:40]
    _, rot, _, _ = mj_site_pose_jac(mj_model, q)
    ref = np.arccos(np.clip(-rot[:, 2, 2], -1.0, 1.0))
    np.testing.assert_allclose(np.asarray(tool_tilt(robot, q, ORIENTATIONS["down"])), ref, atol=1e-4)
    with pytest.raises(ValueError, match="tool_axis"):
        tool_tilt(robot, q, (0.0, 0.0))


# --- One step against numpy, the options, and small solves (the fast subset of `make mutants`) ----
#
# These compile a handful of small programs (one step, or a solve of <= 64 targets), so that a
# mutant of bcjax/ik.py costs seconds. The reference step is numpy float64, written from the
# formula of bcjax.ik's docstring with CPU MuJoCo's position and Jacobian.


def np_task_step(q, e, jac, q_rest, free, k_null, lam_min, max_step, lo, hi):
    """One damped-least-squares step in numpy float64: (q_new (7,), |e| [m], blocked (7,) bool)."""
    dist = np.linalg.norm(e)
    if dist > 4.0:  # the step acts on errors of at most E_MAX = 4 m
        e = e * (4.0 / dist)
    lam2 = e @ e + lam_min**2
    eye = np.eye(len(e))

    def step(mask):
        j = jac * mask
        dq = j.T @ np.linalg.solve(j @ j.T + lam2 * eye, e)
        dn = k_null * (q_rest - q) * mask
        return dq + dn - j.T @ np.linalg.solve(j @ j.T + lam_min**2 * eye, j @ dn)

    dq = step(free)
    blocked = ((q <= lo + 1e-6) & (dq < 0)) | ((q >= hi - 1e-6) & (dq > 0))
    dq = step(np.where(blocked, 0.0, free))
    scale = min(1.0, max_step / np.abs(dq).max())
    return np.clip(q + scale * dq, lo, hi), dist, blocked


@pytest.fixture(scope="module")
def step_cases(robot, mj_model):
    """Start postures (24, 7) float32 (interior, and with joints at a limit), targets 2 cm to 10 m away, rest postures."""
    from conftest import mj_site_pos

    rng = np.random.default_rng(17)
    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    q = rng.uniform(lo + 0.2, hi - 0.2, (24, 7))
    for i in range(8, 16):  # rows 8-15: three joints exactly at a limit each
        for j in rng.choice(7, 3, replace=False):
            q[i, j] = (lo, hi)[int(rng.integers(2))][j]
    q = q.astype(np.float32)
    x = mj_site_pos(mj_model, q)
    dx = rng.normal(size=(24, 3))
    dx *= np.repeat([0.02, 0.1, 0.5], 8)[:, None] / np.linalg.norm(dx, axis=-1, keepdims=True)
    dx[[7, 15, 23]] = [[10.0, 0.0, 0.0], [0.0, -6.0, 1.0], [0.0, 0.0, 5.0]]  # beyond E_MAX
    x_t = (x + dx).astype(np.float32)
    q_rest = np.tile(np.asarray(robot.q_rest), (24, 1))
    q_rest[::2] = rng.uniform(lo, hi, (12, 7))
    return q, x_t, q_rest.astype(np.float32)


@pytest.mark.parametrize("k_null, max_step", [(0.2, 0.4), (0.0, 0.4), (0.5, 0.05)], ids=["pull", "no-pull", "capped"])
def test_dls_step_matches_numpy(robot, mj_model, step_cases, k_null, max_step):
    """dls_step equals the damped least-squares step in numpy float64 (CPU MuJoCo's J; error capped at 4 m,
    joints at a limit pushed outward frozen, step capped at max_step, clipped into the limits) within 2e-5 rad,
    and its err is |x_target - fk(q)| within 1e-6 m."""
    from conftest import mj_site_jacp, mj_site_pos

    from bcjax.ik_solver.solve import dls_step

    q, x_t, q_rest = step_cases
    f = jax.jit(jax.vmap(lambda q, x, r: dls_step(robot, q, x, r, k_null=k_null, lam_min=1e-3, max_step=max_step)))
    q_new, err = (np.asarray(a) for a in f(q, x_t, q_rest))
    x, jac = mj_site_pos(mj_model, q), mj_site_jacp(mj_model, q)
    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    ref = [
        np_task_step(
            qi.astype(np.float64), xt - xi, ji, qr.astype(np.float64), np.ones(7), k_null, 1e-3, max_step, lo, hi
        )
        for qi, xt, xi, ji, qr in zip(q, x_t, x, jac, q_rest)
    ]
    assert sum(r[2].any() for r in ref) >= 3  # the frozen-joint branch is exercised
    np.testing.assert_allclose(q_new, np.stack([r[0] for r in ref]), rtol=0, atol=2e-5)
    np.testing.assert_allclose(err, [r[1] for r in ref], rtol=1e-6, atol=1e-6)


def test_refine_step_matches_numpy_on_both_branches(robot, mj_model, step_cases):
    """One refine step equals the numpy float64 DLS step without the pull (2e-5 rad), on a batch where some
    element has a joint blocked at a limit (the batch re-solves) and on one where none has (it skips that)."""
    from conftest import mj_site_jacp, mj_site_pos

    q, x_t, _ = step_cases
    x, jac = mj_site_pos(mj_model, q), mj_site_jacp(mj_model, q)
    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    ref = [
        np_task_step(qi.astype(np.float64), xt - xi, ji, qi.astype(np.float64), np.ones(7), 0.0, 1e-3, 0.4, lo, hi)
        for qi, xt, xi, ji in zip(q, x_t, x, jac)
    ]
    blocked = np.array([r[2].any() for r in ref])
    ref_q = np.stack([r[0] for r in ref])
    step = jax.jit(lambda x, q: bcjax.refine(robot, x, q, steps=1))
    interior = ~blocked & (np.arange(24) < 8)
    assert blocked.sum() >= 3 and interior.sum() >= 4
    np.testing.assert_allclose(np.asarray(step(x_t, q)), ref_q, rtol=0, atol=2e-5)
    np.testing.assert_allclose(np.asarray(step(x_t[interior], q[interior])), ref_q[interior], rtol=0, atol=2e-5)


def test_task_step_matches_numpy(robot, step_cases):
    """task_step on a general 5-row task (random e, J, one joint fixed) equals the numpy float64 step within 2e-5 rad."""
    from bcjax.ik_solver.solve import task_step

    q, _, q_rest = step_cases
    rng = np.random.default_rng(4)
    e = (rng.normal(size=(24, 5)) * 0.05).astype(np.float32)
    e[[7, 15]] *= 200.0  # beyond E_MAX
    jac = (rng.normal(size=(24, 5, 7)) * 0.3).astype(np.float32)
    free = np.ones(7, np.float32)
    free[5] = 0.0
    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    f = jax.jit(jax.vmap(lambda q, e, j, r: task_step(robot, q, e, j, r, free, k_null=0.3, lam_min=1e-3, max_step=0.4)))
    got = np.asarray(f(q, e, jac, q_rest))
    ref = [
        np_task_step(*(np.float64(a) for a in (qi, ei, ji, qr, free)), 0.3, 1e-3, 0.4, lo, hi)
        for qi, ei, ji, qr in zip(q, e, jac, q_rest)
    ]
    assert sum(r[2].any() for r in ref) >= 3
    np.testing.assert_allclose(got, np.stack([r[0] for r in ref]), rtol=0, atol=2e-5)
    assert (got[:, 5] == q[:, 5]).all()  # the fixed joint does not move


def test_capped_error_scales_long_errors_only():
    """capped_error leaves errors up to 4 m unchanged and scales longer ones to 4 m along the same direction,
    returning the true length (also beyond 1e18 m; inf beyond float32's range)."""
    from bcjax.ik_solver.constants import E_MAX
    from bcjax.ik_solver.solve import capped_error

    assert E_MAX == 4.0
    f = jax.jit(capped_error)
    for e, dist in [
        ((0.3, 0.4, 0.0), 0.5),
        ((0.0, 4.0, 0.0), 4.0),
        ((30.0, 40.0, 0.0), 50.0),
        ((0.0, 0.0, -1e-3), 1e-3),
        ((3e20, 0.0, -4e20), 5e20),
        ((-2e30, 2e30, 1e30), 3e30),
    ]:
        e = np.asarray(e, np.float64)
        got, d = (np.asarray(a, np.float64) for a in f(jnp.asarray(e, jnp.float32)))
        np.testing.assert_allclose(d, dist, rtol=1e-6)
        np.testing.assert_allclose(got, e * min(1.0, 4.0 / dist), rtol=1e-6, atol=1e-9)
    got, d = f(jnp.asarray([3e38, 3e38, 0.0], jnp.float32))
    assert np.isinf(float(d)) and np.isfinite(np.asarray(got)).all()
    np.testing.assert_allclose(np.asarray(got), [2.0**1.5, 2.0**1.5, 0.0], rtol=1e-6)


def test_ik_options_defaults_and_validation():
    """IKOptions holds the documented defaults, accepts the edges of each range, normalises tool_axis, and
    raises ValueError naming the option for each bad value."""
    from bcjax.ik_solver.solve import IKOptions, options

    o = IKOptions()
    assert (o.iters, o.restarts, o.tol, o.k_null, o.lam_min, o.max_step, o.tool_axis, o.rot_scale) == (
        40,
        4,
        1e-4,
        0.2,
        1e-3,
        0.4,
        None,
        0.1,
    )
    assert o.tol_tilt == pytest.approx(np.radians(0.1), rel=1e-12) and hash(o) == hash(IKOptions())
    IKOptions(iters=1, restarts=0, k_null=0.0, tol=1e-12, lam_min=5, max_step=1e-9, tol_tilt=3, rot_scale=1e-6)
    IKOptions(iters=np.int64(2), restarts=np.int32(1), k_null=1.0)
    assert IKOptions(tool_axis=(0, 0, -2)).tool_axis == (0.0, 0.0, -1.0)
    assert IKOptions(tool_axis=[3, 4.0, np.float32(0)]).tool_axis == pytest.approx((0.6, 0.8, 0.0), abs=1e-12)
    assert isinstance(IKOptions(tool_axis=np.array([0.0, 1.0, 0.0])).tool_axis, tuple)
    bad = (
        [("iters", v, "an integer >= 1") for v in (0, -3, 1.0, True, "4")]
        + [("restarts", v, "an integer >= 0") for v in (-1, 2.0, False, None)]
        + [
            (n, v, "a finite number > 0")
            for n in ("tol", "lam_min", "max_step", "tol_tilt", "rot_scale")
            for v in (0, -1e-9, np.inf, np.nan, "0.1")
        ]
        + [("k_null", v, "in [0, 1]") for v in (-0.01, 1.01, np.nan, "0.5")]
        + [
            ("tool_axis", v, "3 finite numbers, not all zero")
            for v in ((0, 0, 0), (1, 0), (np.nan, 0, 1), "xyz", 5, (True, 0, 0), (1, 0, 0, 0), (1e-10, 0, 0))
        ]
    )
    for name, value, text in bad:
        with pytest.raises(ValueError) as info:
            IKOptions(**{name: value})
        assert str(info.value) == f"IK option {name} must be {text}, got {value!r}", name
    base = IKOptions(iters=7, tol=1e-3)
    assert options() == IKOptions() and options(base) == base
    assert options(base, restarts=0) == IKOptions(iters=7, tol=1e-3, restarts=0)


def test_axis_basis_and_tilt_angle():
    """axis_basis gives an orthonormal right-handed (u, v) normal to any axis; tilt_angle equals the float64
    angle between unit vectors, also at 1e-4 rad and at pi."""
    from bcjax.ik_solver.solve import axis_basis, tilt_angle

    for a in [(0, 0, -1), (1, 2, 3), (0, 1, 0), (-5, 0, 0), (0.3, -0.1, 0.9)]:
        a = np.asarray(a, np.float64) / np.linalg.norm(a)
        b = axis_basis(a * 3.0)
        assert b.shape == (3, 2)
        np.testing.assert_allclose(b.T @ b, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(b.T @ a, 0.0, atol=1e-12)
        np.testing.assert_allclose(np.cross(b[:, 0], b[:, 1]), a, atol=1e-12)
    rng = np.random.default_rng(2)
    z = rng.normal(size=(50, 3))
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    a = np.array([0.6, 0.0, -0.8])
    ref = np.arccos(np.clip(z @ a, -1, 1))
    np.testing.assert_allclose(np.asarray(tilt_angle(jnp.asarray(z, jnp.float32), a)), ref, atol=2e-6)
    small = np.array([[0.0, np.sin(1e-4), -np.cos(1e-4)], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(
        np.asarray(tilt_angle(jnp.asarray(small, jnp.float32), (0.0, 0.0, -1.0))), [1e-4, np.pi], rtol=1e-5
    )


def test_pose_task_matches_mujoco(robot, mj_model, q_samples):
    """pose_task's rows, Jacobian [J_pos; rot_scale J_rot], position error and rotation angle equal CPU MuJoCo and
    numpy (the angle of R^T R_target) within 2e-5."""
    from bcjax.ik_solver.solve import pose_task

    q, q2 = q_samples[:12], q_samples[100:112]
    pos, rot, jp, jr = mj_site_pose_jac(mj_model, q)
    _, rot_t, _, _ = mj_site_pose_jac(mj_model, q2)
    x_t = (pos + np.random.default_rng(8).normal(size=pos.shape) * 0.05).astype(np.float32)
    f = jax.jit(jax.vmap(lambda q, x, r: pose_task(robot, q, x, r, 0.3)))
    e, jac, err, ang = (np.asarray(a) for a in f(q, x_t, rot_t.astype(np.float32)))
    e_rot = 0.5 * np.sum(np.cross(rot, rot_t, axis=1), axis=2)
    np.testing.assert_allclose(e, np.concatenate([x_t - pos, 0.3 * e_rot], -1), atol=2e-6)
    np.testing.assert_allclose(jac, np.concatenate([jp, 0.3 * jr], 1), atol=2e-5)
    np.testing.assert_allclose(err, np.linalg.norm(x_t - pos, axis=-1), atol=1e-6)
    cos = (np.einsum("nij,nij->n", rot, rot_t) - 1) / 2
    np.testing.assert_allclose(ang, np.arccos(np.clip(cos, -1, 1)), atol=2e-5)


#: 64 targets: fk of 60 random in-limit postures, two out of reach, one only a restart reaches, one beyond.
SMALL_SPECIAL = [[2.0, 0.0, 0.5], [0.0, 0.0, 2.0], [0.05, 0.0, 0.1], [-0.6, -0.6, 0.1]]


@pytest.fixture(scope="module")
def small(robot, fk_jit):
    """x (64, 3) and q_true (64, 7), and ik_jit / ik under jax.jit on x with the default options, as numpy."""
    q_true = np.asarray(sample_q(robot, jax.random.PRNGKey(11), (64,)))
    x = np.array(fk_jit(robot, q_true))
    x[:4] = SMALL_SPECIAL  # rows 0-3: force restarts
    a = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x))
    b = jax.tree.map(np.asarray, jax.jit(lambda x: bcjax.ik(robot, x))(x))
    return {"x": x, "q_true": q_true, "jit": a, "pure": b}


def test_small_ik_round_trip(robot, fk_jit, mj_model, small):
    """On 64 targets ik_jit converges on >= 60 (the 60 reachable ones and the one a restart reaches), each within
    1e-4 m by CPU MuJoCo and the DH table; err is |fk(q) - x|, converged is err <= tol, q is inside the limits,
    and the out-of-reach ones end within 5 mm of the closest of 200k random postures."""
    from conftest import mj_site_pos

    x, res = small["x"], small["jit"]
    pos = mj_site_pos(mj_model, res.q)
    dist = np.linalg.norm(pos - x, axis=-1)
    assert res.converged[4:].all() and res.converged[2] and not res.converged[[0, 1, 3]].any()
    assert dist[res.converged].max() <= TOL + 1e-6
    assert np.linalg.norm(dh_fk(res.q) - x, axis=-1)[res.converged].max() <= TOL + 2e-6
    np.testing.assert_allclose(res.err, dist, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(res.converged, res.err <= TOL)
    assert res.tilt is None and res.q.shape == (64, 7) and res.err.shape == (64,)
    assert (res.q >= PANDA_MD_Q_MIN - 1e-6).all() and (res.q <= PANDA_MD_Q_MAX + 1e-6).all()
    hand = np.asarray(fk_jit(robot, sample_q(robot, jax.random.PRNGKey(12), (200_000,))))
    best = np.array([np.linalg.norm(hand - x[i], axis=-1).min() for i in (0, 1, 3)])
    seed = np.linalg.norm(mj_site_pos(mj_model, np.asarray(robot.q_rest)[None]) - x[[0, 1, 3]], axis=-1)
    assert (res.err[[0, 1, 3]] <= best + 5e-3).all(), (res.err[[0, 1, 3]], best)
    assert (res.err[[0, 1, 3]] < seed - 0.2).all()


def test_small_ik_jit_equals_pure_ik(small):
    """ik_jit (restarts on the compacted unconverged subset) equals the pure ik under jit target for target."""
    a, b = small["jit"], small["pure"]
    np.testing.assert_array_equal(a.converged, b.converged)
    np.testing.assert_allclose(a.q[b.converged], b.q[b.converged], atol=1e-5)
    np.testing.assert_allclose(a.err, b.err, atol=1e-4)


def test_small_ik_seed_key_and_clipping(robot, small):
    """ik_jit's default key is PRNGKey(0) and another key changes only restarted targets; a seed outside the
    limits acts as its clipped value; a seed of the wrong shape or a non-finite one raises naming q_init."""
    x, a = small["x"], small["jit"]
    k0 = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, key=jax.random.PRNGKey(0)))
    np.testing.assert_array_equal(k0.q, a.q)
    k1 = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, key=jax.random.PRNGKey(1)))
    np.testing.assert_array_equal(k1.q[4:], a.q[4:])
    assert np.abs(k1.q[:4] - a.q[:4]).max() > 1e-3
    q_init = np.asarray(robot.q_rest) + np.array(
        [-4, 0, 0, 0, 0, 0, 2 * np.pi], np.float32
    )  # joints 1, 7 beyond limits
    c = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, q_init=q_init))
    clipped = np.clip(q_init, np.asarray(robot.q_min), np.asarray(robot.q_max))
    d = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, q_init=np.broadcast_to(clipped, (64, 7))))
    np.testing.assert_array_equal(c.q, d.q)
    assert np.abs(c.q - a.q).max() > 1e-3
    with pytest.raises(ValueError, match=r"^q_init must have shape \(\.\.\., 7\)"):
        bcjax.ik_jit(robot, x, q_init=np.zeros(6))
    with pytest.raises(ValueError, match=r"^q_init has non-finite values at index \(5,\)"):
        bcjax.ik_jit(robot, x, q_init=_with_bad(np.zeros((64, 7)), (5, 2), np.nan))


def test_small_ik_q_init_q_rest_and_pull(robot, small):
    """Without the pull a seed near a solution stays near it; with it the redundant joints move toward q_rest,
    and toward another q_rest when given, the hand staying on the target (restarts 0, 100 iterations)."""
    x, q_true = small["x"][4:20], small["q_true"][4:20]
    free = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, q_init=q_true + 0.01, restarts=0, iters=100, k_null=0.0))
    assert free.converged.all() and np.abs(free.q - q_true).max() < 0.05
    q_rest = np.asarray(robot.q_rest)
    pulled = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, q_init=q_true, restarts=0, iters=100))
    assert pulled.converged.all()
    d_pulled, d_free = np.linalg.norm(pulled.q - q_rest, axis=-1), np.linalg.norm(free.q - q_rest, axis=-1)
    assert (d_pulled < d_free - 0.05).mean() >= 0.8, (d_pulled, d_free)
    other = q_rest + np.array([0, 0, 0.5, 0, -0.5, 0, 0.5], np.float32)
    toward = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, q_init=q_true, q_rest=other, restarts=0, iters=100))
    assert toward.converged.all()
    assert (np.linalg.norm(toward.q - other, axis=-1) < np.linalg.norm(pulled.q - other, axis=-1) - 0.05).mean() >= 0.8


@pytest.fixture(scope="module")
def small_held(robot):
    """ik_jit with tool_axis DOWN on 15 box targets and one out of reach (forcing restarts), as numpy."""
    rng = np.random.default_rng(9)
    x = np.concatenate([rng.uniform((0.3, -0.2, 0.3), (0.55, 0.2, 0.6), (15, 3)), [[0.0, 0.0, 2.0]]]).astype(np.float32)
    return x, jax.tree.map(np.asarray, bcjax.ik_jit(robot, x, tool_axis=DOWN))


def test_small_ik_tool_axis(mj_model, small_held):
    """Hand-down IK on 16 targets: the 15 in the box converge within 1e-4 m and 0.1 deg by CPU MuJoCo, the
    reported tilt is MuJoCo's, converged is (err <= tol) & (tilt <= tol_tilt), and the out-of-reach one does not."""
    x, res = small_held
    pos, rot, _, _ = mj_site_pose_jac(mj_model, res.q)
    tilt_ref = np.arccos(np.clip(-rot[:, 2, 2], -1.0, 1.0))
    assert res.converged[:15].all() and not res.converged[15]
    assert np.linalg.norm(pos - x, axis=-1)[:15].max() <= TOL + 1e-6 and tilt_ref[:15].max() <= TOL_TILT + 1e-5
    np.testing.assert_allclose(res.err, np.linalg.norm(pos - x, axis=-1), atol=1e-6)
    np.testing.assert_allclose(res.tilt, tilt_ref, atol=1e-4)
    np.testing.assert_array_equal(res.converged, (res.err <= TOL) & (res.tilt <= TOL_TILT))
    assert np.all(res.q >= PANDA_MD_Q_MIN - 1e-6) and np.all(res.q <= PANDA_MD_Q_MAX + 1e-6)


def test_small_refine(robot, mj_model, small, small_held):
    """refine from 2 mm off: below 1e-4 m after one step and 2e-6 m after two (quadratic), inside the limits;
    with the tool axis held it also brings a 1-degree tilt below 0.01 degrees."""
    from conftest import mj_site_pos

    x, q = small["x"][4:20], small["jit"].q[4:20]
    _, jac = jax.jit(bcjax.fk_jac)(robot, q)
    dq = np.random.default_rng(1).normal(size=q.shape).astype(np.float32)
    guess = q + dq * (0.002 / np.linalg.norm(np.einsum("nij,nj->ni", np.asarray(jac), dq), axis=-1))[:, None]
    ref = jax.jit(bcjax.refine, static_argnames="steps")
    errs = [
        np.linalg.norm(mj_site_pos(mj_model, np.asarray(ref(robot, x, guess, steps=k))) - x, axis=-1) for k in (0, 1, 2)
    ]
    assert 1.5e-3 < np.median(errs[0]) < 3e-3 and errs[1].max() <= 1e-4 and errs[2].max() <= 2e-6, errs
    xh, qh = small_held[0][:15], small_held[1].q[:15]
    qt = qh + np.random.default_rng(2).normal(size=qh.shape).astype(np.float32) * 0.01
    out = np.asarray(jax.jit(lambda x, q: bcjax.refine(robot, x, q, steps=2, tool_axis=DOWN))(xh, qt))
    pos, rot, _, _ = mj_site_pose_jac(mj_model, out)
    assert np.linalg.norm(pos - xh, axis=-1).max() <= 2e-5
    assert np.arccos(np.clip(-rot[:, 2, 2], -1, 1)).max() <= np.radians(0.01)
    assert np.all(out >= PANDA_MD_Q_MIN - 1e-6) and np.all(out <= PANDA_MD_Q_MAX + 1e-6)


@pytest.mark.parametrize("batch", [(), (2, 3)], ids=["scalar", "AxB"])
def test_small_ik_batch_shapes(robot, small, batch):
    """ik_jit maps targets batch + (3,) to q batch + (7,) and err / converged batch, equal to the flat solve."""
    n = int(np.prod(batch, dtype=int))
    res = bcjax.ik_jit(robot, small["x"][4 : 4 + n].reshape(batch + (3,)))
    assert res.q.shape == batch + (7,) and res.err.shape == batch and res.converged.shape == batch
    assert res.converged.dtype == bool
    np.testing.assert_allclose(np.asarray(res.q).reshape(n, 7), small["jit"].q[4 : 4 + n], rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(res.err).reshape(n), small["jit"].err[4 : 4 + n], rtol=0, atol=1e-6)


def test_small_refine_broadcasts(robot, small):
    """refine broadcasts one target (3,) against guesses (4, 7) as the tiled target does, takes 2 steps by default,
    computes in float32 for integer input, and with steps=0 only clips."""
    x, q = small["x"][4], small["jit"].q[4:8] + 0.01
    a = np.asarray(bcjax.refine(robot, x, q, steps=1))
    b = np.asarray(bcjax.refine(robot, np.tile(x, (4, 1)), q, steps=1))
    assert a.shape == (4, 7)
    np.testing.assert_array_equal(a, b)
    c = np.asarray(bcjax.refine(robot, small["x"][4:8], q[0], steps=1))  # many targets, one guess
    np.testing.assert_array_equal(c, np.asarray(bcjax.refine(robot, small["x"][4:8], np.tile(q[0], (4, 1)), steps=1)))
    d = np.asarray(bcjax.refine(robot, x, q.reshape(2, 2, 7), steps=1))
    assert d.shape == (2, 2, 7)
    np.testing.assert_array_equal(d.reshape(4, 7), a)
    np.testing.assert_array_equal(np.asarray(bcjax.refine(robot, x, q)), np.asarray(bcjax.refine(robot, x, q, steps=2)))
    ints = bcjax.refine(robot, np.array([0, 0, 1]), np.array([0, 0, 0, -1, 0, 1, 0]), steps=1)  # integer input
    assert ints.dtype == jnp.float32
    np.testing.assert_array_equal(
        np.asarray(ints),
        np.asarray(
            bcjax.refine(
                robot, np.array([0.0, 0.0, 1.0], np.float32), np.array([0, 0, 0, -1, 0, 1, 0], np.float32), steps=1
            )
        ),
    )
    far = q + np.array([0, 0, 0, 0, 0, 0, 7.0], np.float32)
    np.testing.assert_array_equal(
        np.asarray(bcjax.refine(robot, x, far, steps=0)), np.clip(far, np.asarray(robot.q_min), np.asarray(robot.q_max))
    )


def test_ik_phases_count_steps_and_restarts(robot, mj_model):
    """With iters=1 and a tolerance nothing meets, ik and ik_jit return the best (strictly lowest error, first on
    ties) of: one step from the seed with the pull, and one step without it from each of `restarts` random
    postures drawn from the target's key (split once per restart); numpy steps with CPU MuJoCo's J (2e-5 rad)."""
    from conftest import mj_site_jacp, mj_site_pos

    x = np.array([[0.45, 0.1, 0.5], [0.3, -0.3, 0.6], [0.5, 0.0, 0.2], [1.5, 0.0, 0.5]], np.float32)
    o = bcjax.IKOptions(iters=1, restarts=3, tol=1e-9)
    key = jax.random.PRNGKey(5)
    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    q_rest = np.asarray(robot.q_rest, np.float64)

    def np_step(q, xt, k_null):
        q = np.asarray(q, np.float32)
        e = xt - mj_site_pos(mj_model, q[None])[0]
        jac = mj_site_jacp(mj_model, q[None])[0]
        q_new = np_task_step(q.astype(np.float64), e, jac, q_rest, np.ones(7), k_null, 1e-3, 0.4, lo, hi)[0]
        return q_new, np.linalg.norm(mj_site_pos(mj_model, q_new.astype(np.float32)[None])[0] - xt)

    want_q, want_err = [], []
    for xt, k in zip(x.astype(np.float64), jax.random.split(key, len(x))):
        best = np_step(q_rest, xt, 0.2)
        for _ in range(o.restarts):
            k, sub = jax.random.split(k)
            cand = np_step(np.asarray(sample_q(robot, sub)), xt, 0.0)
            if cand[1] < best[1]:
                best = cand
        want_q.append(best[0])
        want_err.append(best[1])
    # The tool-axis phase: one step of the 5-row task (rows x - fk, -0.1 B^T z; J = [J_pos; 0.1 B^T (w_i x z)]).
    from bcjax.ik_solver.solve import axis_basis

    basis = axis_basis(DOWN)
    pos, rot, jp, jr = mj_site_pose_jac(mj_model, np.asarray(robot.q_rest)[None])
    z = rot[0][:, 2]
    held = bcjax.ik_jit(robot, x, opts=bcjax.IKOptions(iters=1, restarts=0, tool_axis=DOWN))
    for xt, got in zip(x.astype(np.float64), np.asarray(held.q)):
        e = np.concatenate([xt - pos[0], -0.1 * basis.T @ z])
        jac = np.concatenate([jp[0], 0.1 * basis.T @ np.cross(jr[0], z[:, None], axis=0)])
        np.testing.assert_allclose(
            got, np_task_step(q_rest, e, jac, q_rest, np.ones(7), 0.2, 1e-3, 0.4, lo, hi)[0], rtol=0, atol=2e-5
        )
    pure = jax.jit(lambda x, k: bcjax.ik(robot, x, key=k, opts=o))(x, key)
    for res in (pure, bcjax.ik_jit(robot, x, key=key, opts=o)):
        np.testing.assert_allclose(np.asarray(res.q), np.stack(want_q), rtol=0, atol=2e-5)
        np.testing.assert_allclose(np.asarray(res.err), want_err, rtol=0, atol=2e-6)
        assert not np.asarray(res.converged).any()


def test_pure_ik_tool_axis_equals_ik_jit(robot, small_held):
    """bcjax.ik under jax.jit with tool_axis DOWN gives ik_jit's q (1e-5 rad), err, tilt and converged."""
    x, res = small_held
    got = jax.tree.map(np.asarray, jax.jit(lambda x: bcjax.ik(robot, x, tool_axis=DOWN))(x))
    np.testing.assert_array_equal(got.converged, res.converged)
    np.testing.assert_allclose(got.q[:15], res.q[:15], rtol=0, atol=1e-5)
    np.testing.assert_allclose(got.tilt[:15], res.tilt[:15], rtol=0, atol=1e-5)
    np.testing.assert_allclose(got.err, res.err, rtol=0, atol=1e-4)


def test_tool_tilt_rejects_bad_q(robot):
    """tool_tilt raises ValueError naming q for a wrong last dimension, and naming tool_axis for a short, non-finite
    or zero axis."""
    from bcjax.ik_solver.solve import tool_tilt

    with pytest.raises(ValueError, match=r"^q must have shape \(\.\.\., 7\)"):
        tool_tilt(robot, np.zeros((4, 6), np.float32), DOWN)
    for axis in ((1.0, 0.0), (np.nan, 0.0, 1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match=r"^tool_axis must be 3 finite numbers, not all zero"):
            tool_tilt(robot, np.zeros((4, 7), np.float32), axis)


def test_refine_honours_opts(robot, small):
    """refine applies opts (here max_step 1e-3 rad: no joint moves further in one step) as well as overrides."""
    x, q = small["x"][4:8], small["jit"].q[4:8] + 0.05
    free = np.abs(np.asarray(bcjax.refine(robot, x, q, steps=1)) - q).max()
    capped = np.abs(np.asarray(bcjax.refine(robot, x, q, steps=1, opts=bcjax.IKOptions(max_step=1e-3))) - q).max()
    assert free > 0.01 and capped <= 1e-3 + 1e-6, (free, capped)


def test_ik_jit_under_user_jit_passes_every_argument(robot, small):
    """ik_jit inside a user's jax.jit (where it falls back to ik) honours q_init, q_rest, key and opts: it equals
    ik_jit called outside with the same arguments (1e-5 rad)."""
    x, q_true = small["x"][4:20], small["q_true"][4:20]
    other = np.asarray(robot.q_rest) + np.array([0, 0, 0.5, 0, -0.5, 0, 0.5], np.float32)
    o = bcjax.IKOptions(restarts=0, iters=100)
    outside = bcjax.ik_jit(robot, x, q_true, q_rest=other, key=jax.random.PRNGKey(3), opts=o)
    inside = jax.jit(lambda x, q0, r, k: bcjax.ik_jit(robot, x, q0, q_rest=r, key=k, opts=o))(
        x, q_true, other, jax.random.PRNGKey(3)
    )
    np.testing.assert_allclose(np.asarray(inside.q), np.asarray(outside.q), rtol=0, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(inside.converged), np.asarray(outside.converged))


@pytest.mark.parametrize("fn", ["ik", "ik_jit", "refine"])
def test_ik_errors_name_the_argument(robot, fn):
    """ik, ik_jit and refine name the argument in their shape and non-finite errors (x_target, q_init / q0)."""
    f = getattr(bcjax, fn)
    seed = "q0" if fn == "refine" else "q_init"
    call = (lambda x, q: f(robot, x, q, steps=1)) if fn == "refine" else (lambda x, q: f(robot, x, q, restarts=0))
    x, q = np.full((2, 3), 0.4, np.float32), np.zeros((2, 7), np.float32)
    with pytest.raises(ValueError, match=r"^x_target must have shape \(\.\.\., 3\), got \(2, 4\)$"):
        call(np.zeros((2, 4), np.float32), q)
    with pytest.raises(ValueError, match=r"^x_target has non-finite values at index \(1,\)"):
        call(_with_bad(x, (1, 2), np.inf), q)
    with pytest.raises(ValueError, match=rf"^{seed} must have shape \(\.\.\., 7\), got \(2, 6\)$"):
        call(x, np.zeros((2, 6), np.float32))
    with pytest.raises(ValueError, match=rf"^{seed} has non-finite values at index \(0,\)"):
        call(x, _with_bad(q, (0, 4), np.nan))

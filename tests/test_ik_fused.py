"""bcjax.ik_solver.fused (the GPU kernel of ik_jit's position-only phases) against ik's XLA path.

The kernel runs here through Pallas's interpreter: the same kernel body and
block layout as on a GPU, evaluated by XLA on the CPU.
"""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcjax
from bcjax.ik_solver import fused as ik_fused
from bcjax.robot.chain import sample_q

ik_mod = importlib.import_module("bcjax.ik_solver.solve")
OPTS = ik_mod.IKOptions()


@pytest.fixture(scope="module")
def consts(robot):
    return ik_fused.constants(robot, robot.q_rest)


def test_soa_step_equals_the_float64_step(robot, consts, mj_model):
    """One structure-of-arrays step equals the numpy float64 step of tests/test_ik.py (CPU MuJoCo's position and
    Jacobian) within 5e-5 rad, as ik.dls_step does, on random postures, postures at their limits pushed outward
    (the blocked-joint re-solve), and targets 10 m and 1e20 m away (the error cap)."""
    from conftest import mj_site_jacp, mj_site_pos
    from test_ik import np_task_step

    n = 192
    q = np.array(sample_q(robot, jax.random.PRNGKey(3), (n,)))
    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    q[:64, [1, 3]] = lo[[1, 3]]  # at the lower limits of joints 2 and 4
    q[64:128, [0, 5]] = hi[[0, 5]]
    x = np.array(bcjax.fk(robot, sample_q(robot, jax.random.PRNGKey(4), (n,))))
    x[:64] = x[:64] + np.array([0.0, 0.0, -0.3])
    x[128] = (10.0, 0.0, 0.0)
    x[129] = (1e20, -1e20, 0.0)
    step = jax.jit(
        lambda q, x: jnp.stack(
            ik_fused.dls_step_soa(
                consts, list(q.T), list(x.T), k_null=OPTS.k_null, lam_min=OPTS.lam_min, max_step=OPTS.max_step
            ),
            -1,
        )
    )
    got = np.asarray(step(q, x))
    xla = np.asarray(
        jax.jit(
            jax.vmap(
                lambda qi, xi: ik_mod.dls_step(
                    robot, qi, xi, robot.q_rest, k_null=OPTS.k_null, lam_min=OPTS.lam_min, max_step=OPTS.max_step
                )[0]
            )
        )(q, x)
    )
    pos, jacs = mj_site_pos(mj_model, q), mj_site_jacp(mj_model, q)
    rest = np.asarray(robot.q_rest, np.float64)
    want, blocked = [], []
    for qi, xi, p, jac in zip(q.astype(np.float64), x.astype(np.float64), pos, jacs):
        q_new, _, b = np_task_step(qi, xi - p, jac, rest, np.ones(7), OPTS.k_null, OPTS.lam_min, OPTS.max_step, lo, hi)
        want.append(q_new)
        blocked.append(b.any())
    assert np.mean(blocked[:128]) > 0.2, "the case must exercise the re-solve with held joints"
    np.testing.assert_allclose(got, np.stack(want), rtol=0, atol=5e-5)
    np.testing.assert_allclose(xla, np.stack(want), rtol=0, atol=5e-5)
    assert (got >= lo).all() and (got <= hi).all()


def test_kernel_phase_equals_xla_phase(robot, consts):
    """The kernel's 40-iteration phase equals ik's (1e-4 rad, err 5e-6 m: float32 rounding of fk) on 200 targets (not a whole number
    of blocks: padded lanes), from the rest posture with the pull and from random seeds without it."""
    n = 200
    x = np.asarray(bcjax.fk(robot, sample_q(robot, jax.random.PRNGKey(5), (n,))))
    q0 = np.broadcast_to(np.asarray(robot.q_rest), (n, 7))
    ref = jax.tree.map(np.asarray, ik_mod._first_batch(robot, x, q0, robot.q_rest, OPTS))
    q, err = (
        np.asarray(a)
        for a in ik_fused.phase(
            x,
            q0,
            consts=consts,
            iters=OPTS.iters,
            k_null=OPTS.k_null,
            lam_min=OPTS.lam_min,
            max_step=OPTS.max_step,
            interpret=True,
        )
    )
    assert q.shape == (n, 7) and err.shape == (n,)
    np.testing.assert_allclose(q, ref[0], atol=1e-4)
    np.testing.assert_allclose(err, ref[1], atol=5e-6)
    assert (err <= OPTS.tol).mean() >= 0.98
    seeds = np.asarray(sample_q(robot, jax.random.PRNGKey(6), (n,)))
    q_free, err_free = (
        np.asarray(a)
        for a in ik_fused.phase(
            x,
            seeds,
            consts=consts,
            iters=OPTS.iters,
            k_null=0.0,
            lam_min=OPTS.lam_min,
            max_step=OPTS.max_step,
            interpret=True,
        )
    )
    ref_free = jax.jit(jax.vmap(lambda xi, qi: ik_mod._phase(robot, xi, qi, robot.q_rest, 0.0, OPTS)))(x, seeds)
    close = np.abs(q_free - np.asarray(ref_free[0])).max(axis=-1) <= 1e-4
    assert close.mean() >= 0.95, close.mean()  # a few free descents from random seeds amplify rounding
    np.testing.assert_array_equal(err_free <= OPTS.tol, np.asarray(ref_free[1]) <= OPTS.tol)


def test_ik_jit_kernel_path_equals_ik(robot, monkeypatch, fk_jit):
    """ik_jit through the kernel (the first phase and the restarts in one call) agrees with the pure ik: the same converged
    targets, q within 1e-4 rad where the first phase converges, err within 1e-5 m (1 mm out of reach), and the restart
    reaches the target that only a restart can (64 targets with 4 special ones, as tests/test_ik.py)."""
    from test_ik import SMALL_SPECIAL

    x = np.array(fk_jit(robot, sample_q(robot, jax.random.PRNGKey(11), (64,))))
    x[:4] = SMALL_SPECIAL
    pure = jax.tree.map(np.asarray, jax.jit(lambda x: bcjax.ik(robot, x))(x))
    monkeypatch.setattr(ik_mod, "_kernel_mode", lambda o: "interpret" if o.tool_axis is None else None)
    got = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x))
    np.testing.assert_array_equal(got.converged, pure.converged)
    assert got.converged[2] and got.converged[4:].all()
    np.testing.assert_allclose(got.q[4:], pure.q[4:], atol=1e-4)
    conv = pure.converged
    np.testing.assert_allclose(got.err[conv], pure.err[conv], atol=1e-5)
    # Out of reach: the best of the same random restarts, whose free descents amplify rounding.
    np.testing.assert_allclose(got.err[~conv], pure.err[~conv], atol=1e-3)
    np.testing.assert_allclose(got.err, np.linalg.norm(np.asarray(fk_jit(robot, got.q)) - x, axis=-1), atol=1e-6)


def test_kernel_mode_follows_backend_task_and_environment(monkeypatch):
    """The kernel serves position-only IK on GPUs; a tool axis, a CPU backend or BCJAX_IK_KERNEL=0 keeps XLA."""
    assert ik_mod._kernel_mode(OPTS) is None  # this suite runs on CPUs
    monkeypatch.setattr(ik_fused, "_UNAVAILABLE", [])
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert ik_mod._kernel_mode(OPTS) == "kernel"
    assert ik_mod._kernel_mode(ik_mod.options(tool_axis=(0, 0, -1))) is None
    monkeypatch.setenv("BCJAX_IK_KERNEL", "0")
    assert ik_mod._kernel_mode(OPTS) is None


def test_a_kernel_that_cannot_be_built_falls_back_to_xla(robot, monkeypatch, fk_jit):
    """Where the kernel fails to build, ik_jit warns once naming the error and returns the XLA path's result, and
    later calls skip the attempt."""
    x = np.asarray(fk_jit(robot, sample_q(robot, jax.random.PRNGKey(13), (64,))))
    want = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x))
    monkeypatch.setattr(ik_fused, "_UNAVAILABLE", [])
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")  # "kernel" on this CPU: Pallas refuses to lower it
    assert ik_mod._kernel_mode(OPTS) == "kernel"
    with pytest.warns(RuntimeWarning, match="fused IK kernel could not be built"):
        got = jax.tree.map(np.asarray, bcjax.ik_jit(robot, x))
    np.testing.assert_allclose(got.q, want.q, atol=1e-5)  # (the patched backend name may switch fk's sin/cos form)
    np.testing.assert_allclose(got.err, want.err, atol=1e-6)
    assert ik_fused.unavailable() and ik_mod._kernel_mode(OPTS) is None


def test_solve_restarts_keep_converged_targets_and_take_the_best(robot, consts):
    """In ik_fused.solve a target converged by the first phase keeps that result, even in a block that runs
    restarts; an unconverged one ends at the best of its restart candidates (each a phase from its seed, without the
    pull), taken only while it is unconverged: q within 1e-4 rad (float32 rounding through a descent) of that rule
    applied to separate phases, on 200 reachable targets with 12-iteration phases (a quarter need restarts) and 3
    restarts (seed rows padded to 4).
    A target out of reach ends no worse than its first phase (its free descents amplify rounding: not compared)."""
    n, restarts, far = 200, 3, 130
    x = np.array(bcjax.fk(robot, sample_q(robot, jax.random.PRNGKey(21), (n,))))
    x[far] = (2.0, 0.0, 0.5)
    q0 = np.broadcast_to(np.asarray(robot.q_rest), (n, 7))
    seeds = np.asarray(sample_q(robot, jax.random.PRNGKey(22), (restarts, n)))
    kw = dict(consts=consts, iters=12, lam_min=OPTS.lam_min, max_step=OPTS.max_step, interpret=True)
    q_first, err_first = (np.asarray(a) for a in ik_fused.phase(x, q0, k_null=OPTS.k_null, **kw))
    first_ok = err_first <= OPTS.tol
    assert 0.5 < first_ok[:128].mean() < 1 and 0.5 < first_ok[128:].mean() < 1  # both blocks restart
    q_best, err_best = q_first.copy(), err_first.copy()
    for r in range(restarts):
        q_c, err_c = (np.asarray(a) for a in ik_fused.phase(x, seeds[r], k_null=0.0, **kw))
        better = (err_best > OPTS.tol) & (err_c < err_best)
        q_best[better], err_best[better] = q_c[better], err_c[better]
    q, err = (np.asarray(a) for a in ik_fused.solve(x, q0, seeds, tol=OPTS.tol, k_null=OPTS.k_null, **kw))
    near = np.arange(n) != far
    np.testing.assert_allclose(q[first_ok], q_first[first_ok], rtol=0, atol=1e-4)
    np.testing.assert_array_equal(err[near] <= OPTS.tol, err_best[near] <= OPTS.tol)
    np.testing.assert_allclose(q[near], q_best[near], rtol=0, atol=1e-4)
    np.testing.assert_allclose(err[near], err_best[near], rtol=0, atol=1e-6)
    assert (err[near] <= OPTS.tol).mean() > first_ok[near].mean() + 0.15  # the restarts reached more targets
    assert np.isfinite(q[far]).all() and err[far] <= err_first[far]

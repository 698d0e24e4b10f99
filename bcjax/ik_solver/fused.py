"""The position-IK phase as one fused GPU kernel: every iteration's FK, Jacobian and damped 3x3 solve in registers.

``bcjax.ik``'s phase is ``iters`` damped-least-squares steps (``ik.dls_step``).
Traced by XLA, each step becomes several GPU kernels with the batch's
Jacobians and solves written to memory between them, so a phase is bound by
that memory traffic, not by its arithmetic. Here the same arithmetic is
written as scalar operations on one block of targets (structure of arrays: a
joint angle is one array of the block's shape) inside a Pallas kernel, with
the iteration loop in the kernel, so a phase reads each target and seed once
and writes each solution once. ``solve`` also runs the restarts in the same
kernel: a block runs restart r only while one of its targets is unconverged.
ik_jit's rate through it: ``python -m bcjax.bench ik`` (bench/<device>.md on a
GPU; with ``BCJAX_IK_KERNEL=0``, the XLA path's).

The numbers are those of ``ik.dls_step`` (position task, error cap, damping
rule, null-space pull, blocked-joint re-solve, step cap, clip) up to float32
rounding: tests/test_ik_fused.py compares the kernel, run by Pallas's
interpreter on the CPU, with ``ik``'s phase. ``ik.ik_jit`` uses it on GPUs
for position-only IK; elsewhere, and for a tool axis, the XLA path runs. Where
the kernel cannot be built (a GPU stack without Pallas's Triton backend),
ik_jit warns once and keeps the XLA path; ``BCJAX_IK_KERNEL=0`` skips it.
"""

from __future__ import annotations

import functools
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from bcjax.ik_solver.constants import E_MAX, LIMIT_EPS
from bcjax.robot.chain import N_JOINTS, Robot
from bcjax.robot.kinematics import _chain_soa, _hinge_columns

#: Targets per kernel program (a power of two, as Triton needs) and warps per program.
BLOCK = 128
NUM_WARPS = 4
_UNAVAILABLE: list[str] = []  # why the kernel could not be built in this process, once it failed


def unavailable() -> bool:
    """True once building the kernel has failed in this process (ik_jit then stays on the XLA path)."""
    return bool(_UNAVAILABLE)


def mark_unavailable(error: Exception) -> None:
    """Record a failed kernel build and warn once, naming the error."""
    import warnings

    _UNAVAILABLE.append(f"{type(error).__name__}: {error}"[:500])
    warnings.warn(
        f"bcjax.ik_jit: the fused IK kernel could not be built here ({_UNAVAILABLE[0]}); "
        "using the XLA path (set BCJAX_IK_KERNEL=0 to skip the attempt)",
        RuntimeWarning,
        stacklevel=3,
    )


_CONSTANTS: weakref.WeakKeyDictionary[Robot, tuple] = weakref.WeakKeyDictionary()  # per robot, at its own q_rest


def constants(robot: Robot, q_rest) -> tuple:
    """The kernel's static numbers, ``(chain, q_min, q_max, q_rest)`` as Python floats.

    Reads the arrays to the host: once per robot for its own ``q_rest`` (kept while the robot lives), on every call
    for another.
    """
    own = q_rest is robot.q_rest
    if own and robot in _CONSTANTS:
        return _CONSTANTS[robot]
    as_floats = lambda a: tuple(float(v) for v in np.asarray(a, np.float64).reshape(N_JOINTS))  # noqa: E731
    consts = robot.chain, as_floats(robot.q_min), as_floats(robot.q_max), as_floats(q_rest)
    if own:
        _CONSTANTS[robot] = consts
    return consts


def _arr(v, like):
    """v (a trace-time float or an array) as an array of ``like``'s shape."""
    return jnp.full_like(like, v) if isinstance(v, float) else v


def _fk_jac_soa(chain, q):
    """(x (3 arrays), J (3 x 7 arrays, row-major)) of q (7 arrays) [m, m/rad]."""
    x, _, origins, axes = _chain_soa(chain, [(jnp.cos(qi), jnp.sin(qi)) for qi in q])
    cols = _hinge_columns(x, origins, axes)
    return [_arr(v, q[0]) for v in x], [[_arr(cols[i][k], q[0]) for i in range(N_JOINTS)] for k in range(3)]


def _solve_sym3(a, d, b):
    """(A + d I)^-1 b for A symmetric 3x3 given as its entries a = (a00, a01, a02, a11, a12, a22), by cofactors."""
    a00, a01, a02, a11, a12, a22 = a
    a00, a11, a22 = a00 + d, a11 + d, a22 + d
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return [
        (c00 * b[0] + c01 * b[1] + c02 * b[2]) * inv_det,
        (c01 * b[0] + c11 * b[1] + c12 * b[2]) * inv_det,
        (c02 * b[0] + c12 * b[1] + c22 * b[2]) * inv_det,
    ]


def _capped(e):
    """ik.capped_error in structure of arrays: (e scaled to length <= E_MAX (3 arrays), |e| [m])."""

    s = 2.0**-70
    big = jnp.maximum(jnp.maximum(jnp.abs(e[0]), jnp.abs(e[1])), jnp.abs(e[2])) > 1e18
    es = [jnp.where(big, v * s, v) for v in e]
    ss = es[0] * es[0] + es[1] * es[1] + es[2] * es[2]
    ns = jnp.where(ss > 0, jnp.sqrt(jnp.where(ss > 0, ss, 1.0)), 0.0)
    dist = jnp.where(big, ns / s, ns)
    far = dist > E_MAX
    k = E_MAX / jnp.where(far, ns, 1.0)
    return [jnp.where(far, v * k, u) for v, u in zip(es, e)], dist


def _dq(jac, e, lam2, q, rest, k_null, lam_min, free):
    """ik._dls_dq in structure of arrays; ``free`` is 7 bool arrays (False: the joint is held) or None (all free)."""
    j = jac if free is None else [[jnp.where(f, v, 0.0) for v, f in zip(row, free)] for row in jac]
    pairs = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    a = [sum(j[r][i] * j[c][i] for i in range(N_JOINTS)) for r, c in pairs]
    y = _solve_sym3(a, lam2, e)
    dq = [j[0][i] * y[0] + j[1][i] * y[1] + j[2][i] * y[2] for i in range(N_JOINTS)]
    if k_null == 0:
        return dq
    dn = [k_null * (r - qi) for r, qi in zip(rest, q)]
    if free is not None:
        dn = [jnp.where(f, v, 0.0) for v, f in zip(dn, free)]
    b = [sum(j[k][i] * dn[i] for i in range(N_JOINTS)) for k in range(3)]
    z = _solve_sym3(a, lam_min**2, b)
    return [dqi + dni - (j[0][i] * z[0] + j[1][i] * z[1] + j[2][i] * z[2]) for i, (dqi, dni) in enumerate(zip(dq, dn))]


def dls_step_soa(consts, q, x_target, *, k_null: float, lam_min: float, max_step: float):
    """ik.dls_step on structure-of-arrays inputs: q (7 arrays) [rad], x_target (3 arrays) [m] -> q_new (7 arrays)."""

    chain, q_min, q_max, rest = consts
    x, jac = _fk_jac_soa(chain, q)
    e, _ = _capped([t - v for t, v in zip(x_target, x)])
    lam2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + lam_min**2
    dq = _dq(jac, e, lam2, q, rest, k_null, lam_min, None)
    free = [
        ~(((qi <= lo + LIMIT_EPS) & (d < 0)) | ((qi >= hi - LIMIT_EPS) & (d > 0)))
        for qi, d, lo, hi in zip(q, dq, q_min, q_max)
    ]
    dq = _dq(jac, e, lam2, q, rest, k_null, lam_min, free)
    big = functools.reduce(jnp.maximum, [jnp.abs(d) for d in dq])
    scale = jnp.minimum(1.0, max_step / (big + 1e-12))
    return [jnp.clip(qi + scale * d, lo, hi) for qi, d, lo, hi in zip(q, dq, q_min, q_max)]


def _phase_soa(consts, x_target, q, *, iters, k_null, lam_min, max_step):
    """``iters`` DLS steps from q (7 arrays) toward x_target (3 arrays) -> (q (7 arrays), |fk(q) - x_target| [m])."""
    step = functools.partial(dls_step_soa, consts, k_null=k_null, lam_min=lam_min, max_step=max_step)
    q = jax.lax.fori_loop(0, iters, lambda _, qc: tuple(step(list(qc), x_target)), tuple(q))
    x, _ = _fk_jac_soa(consts[0], list(q))
    return list(q), jnp.sqrt(sum((v - t) * (v - t) for v, t in zip(x, x_target)))


def _kernel(*refs, consts, iters, restarts, tol, k_null, lam_min, max_step):
    """One block: the first phase from the given seeds, then restart phases while any target of the block is unconverged.

    refs: 3 target arrays, 7 seed arrays, 7 restart-seed arrays of shape (restarts', block) when restarts > 0,
    then the outputs (7 joint arrays and the error).
    """
    x_target = [r[...] for r in refs[:3]]
    q0 = [r[...] for r in refs[3 : 3 + N_JOINTS]]
    seed_refs = refs[3 + N_JOINTS : 3 + 2 * N_JOINTS] if restarts else ()
    outs = refs[3 + (2 if restarts else 1) * N_JOINTS :]
    phase_ = functools.partial(_phase_soa, consts, x_target, iters=iters, lam_min=lam_min, max_step=max_step)
    q, err = phase_(q0, k_null=k_null)
    if restarts:

        def restart(r, best):
            def run(best):
                q_best, err_best = best
                # As ik._restarts: no rest-posture pull; an element's best changes only while it is unconverged.
                q_c, err_c = phase_([s[r] for s in seed_refs], k_null=0.0)
                better = (err_best > tol) & (err_c < err_best)
                return [jnp.where(better, a, b) for a, b in zip(q_c, q_best)], jnp.where(better, err_c, err_best)

            any_left = jnp.max(jnp.where(best[1] > tol, 1, 0)) > 0
            return jax.lax.cond(any_left, run, lambda b: b, best)

        q, err = jax.lax.fori_loop(0, restarts, restart, (q, err))
    for r, v in zip(outs, list(q) + [err]):
        r[...] = v


@functools.partial(
    jax.jit,
    static_argnames=("consts", "iters", "tol", "k_null", "lam_min", "max_step", "interpret", "block", "num_warps"),
)
def solve(
    x_target,
    q0,
    seeds=None,
    *,
    consts,
    iters: int,
    tol: float = 1e-4,
    k_null: float,
    lam_min: float,
    max_step: float,
    interpret: bool = False,
    block: int = BLOCK,
    num_warps: int = NUM_WARPS,
):
    """Position IK in one kernel: a phase from q0, then restart phases from ``seeds`` for the unconverged targets.

    Args:
        x_target: Targets (n, 3) [m].
        q0: First-phase seeds (n, 7) [rad] (the pull toward the rest posture applies).
        seeds: Restart seeds (restarts, n, 7) [rad], or None for none. Restart r runs (without the pull) in a
            block of targets while any of them is still above ``tol``; an element keeps its best, and changes it
            only while unconverged, as ``ik._restarts`` does.
        consts: From ``constants``.
        iters, tol, k_null, lam_min, max_step: As ``ik.IKOptions`` (tol [m]).
        interpret: Run Pallas's interpreter (any backend, for tests).
        block, num_warps: Targets per program (a power of two) and warps per program: Triton's launch shape.

    Returns:
        (q (n, 7) [rad], err (n,) [m]).
    """
    from jax.experimental import pallas as pl

    n = x_target.shape[0]
    restarts = 0 if seeds is None else seeds.shape[0]
    size = max(block, -(-n // block) * block)
    # Padded lanes: seeds at the rest posture and targets at its hand position, so they start converged, stay
    # finite and never make their block run a restart.
    rest = jnp.asarray(consts[3], jnp.float32)
    x_rest, _ = _fk_jac_soa(consts[0], [rest[j : j + 1] for j in range(N_JOINTS)])
    cols = [
        jnp.concatenate([c, jnp.broadcast_to(xr, (size - n,))])
        for c, xr in zip(jnp.asarray(x_target, jnp.float32).T, x_rest)
    ]
    qs = [jnp.concatenate([c, jnp.full((size - n,), r)]) for c, r in zip(jnp.asarray(q0, jnp.float32).T, rest)]
    spec = pl.BlockSpec((block,), lambda i: (i,))
    in_specs, extra = [spec] * (3 + N_JOINTS), []
    if restarts:
        # One (restarts', size) array per joint, restarts' the next power of two (Triton's block shapes).
        rows = 1 << (restarts - 1).bit_length()
        s = jnp.asarray(seeds, jnp.float32)
        s = jnp.concatenate([s, jnp.broadcast_to(rest, (rows - restarts, n, N_JOINTS))], axis=0)
        s = jnp.concatenate([s, jnp.broadcast_to(rest, (rows, size - n, N_JOINTS))], axis=1)
        extra = [s[:, :, j] for j in range(N_JOINTS)]
        in_specs += [pl.BlockSpec((rows, block), lambda i: (0, i))] * N_JOINTS
    kwargs = {}
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        kwargs["compiler_params"] = plgpu.CompilerParams(num_warps=num_warps, num_stages=1)
    out = pl.pallas_call(
        functools.partial(
            _kernel,
            consts=consts,
            iters=iters,
            restarts=restarts,
            tol=tol,
            k_null=k_null,
            lam_min=lam_min,
            max_step=max_step,
        ),
        out_shape=[jax.ShapeDtypeStruct((size,), jnp.float32)] * (N_JOINTS + 1),
        grid=(size // block,),
        in_specs=in_specs,
        out_specs=[spec] * (N_JOINTS + 1),
        interpret=interpret,
        **kwargs,
    )(*cols, *qs, *extra)
    return jnp.stack(out[:N_JOINTS], axis=-1)[:n], out[N_JOINTS][:n]


def phase(
    x_target,
    q0,
    *,
    consts,
    iters: int,
    k_null: float,
    lam_min: float,
    max_step: float,
    interpret: bool = False,
    block: int = BLOCK,
    num_warps: int = NUM_WARPS,
):
    """``iters`` DLS iterations from q0 (n, 7) [rad] toward x_target (n, 3) [m] in one kernel -> (q (n, 7), err (n,) [m]).

    ``solve`` without restarts.
    """
    return solve(
        x_target,
        q0,
        None,
        consts=consts,
        iters=iters,
        k_null=k_null,
        lam_min=lam_min,
        max_step=max_step,
        interpret=interpret,
        block=block,
        num_warps=num_warps,
    )

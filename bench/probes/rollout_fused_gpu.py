"""Probe: rollout step variants, forward and gradient steps/s at one batch (horizon 50, sigma 0.5, held commands).

    python bench/probes/rollout_fused_gpu.py BATCH VARIANTS OUT.json

Variants: current (bcjax.rollout with MJX's step as written), rollout_fused (bcjax.rollout with the step
through bcjax.fuse, as BCJAX_FUSE=1 gives on GPUs), and hand-written loops (lean: a qpos/qvel carry;
noEULERDAMP: explicit joint damping, which changes the dynamics; unroll: lax.scan unrolled; remat:
jax.checkpoint around the step, so the gradient stores only the carry). The
gradient is that of the mean squared hand error at every step. rollout_fused_h200.json: BATCH 65536,
VARIANTS current,rollout_fused, one H200, jax 0.11.2; rollout_remat_h200.json: BATCH 65536,
VARIANTS current,lean_remat,fused_remat, one H200, jax 0.11.2. Both JSONs' fused variants ran the first
bcjax.fuse (small dots, Cholesky and triangular solves as batched multiply-sums); bcjax.fuse is now
fuse.scalarise (every array as scalars), which these variants run today; rollout_profile_gpu.py times it
as bcjax.rollout runs it (the whole control period, checkpointed).
"""
import sys, time, json
import jax, jax.numpy as jnp, numpy as np
from mujoco import mjx
from bcjax.robot import default_robot, fk
from bcjax.sim import sim_model, rollout
from bcjax import fuse
from bcjax.controller import impedance_torque
from bcjax.bench.rollout import ready_commands, START_OFFSET

r = default_robot()
B = int(sys.argv[1]) if len(sys.argv) > 1 else 1024
T = 50
reps = 3

def lean_one(m, q_cmd, q0, key, sigma, unroll=1, eulerdamp=True, noise_up_front=True, fused=False, remat=False):
    if not eulerdamp:
        m = m.replace(opt=m.opt.replace(disableflags=m.opt.disableflags | mjx.DisableBit.EULERDAMP))
    d0 = mjx.make_data(m)
    scale = sigma * jnp.sqrt(m.opt.timestep)
    keys = jax.random.split(key, T)
    noise = jax.vmap(lambda k: jax.random.normal(k, (7,)))(keys) if noise_up_front else keys
    def raw(qpos, qvel, u):
        d = mjx.step(m, d0.replace(qpos=qpos, qvel=qvel, ctrl=u))
        return d.qpos, d.qvel
    mstep = fuse.scalarise(raw) if fused else raw
    def step(c, inp):
        qpos, qvel = c
        q_d, n = inp
        if not noise_up_front:
            n = jax.random.normal(n, (7,))
        u = impedance_torque(qpos, qvel, q_d, jnp.zeros_like(q_d), m.dof_damping)
        qp, qv = mstep(qpos, qvel, u)
        qv = qv + scale * n
        return (qp, qv), (qp, qv)
    if remat:  # store only the carry per step; the backward pass recomputes the step
        step = jax.checkpoint(step)
    _, (qp, qv) = jax.lax.scan(step, (q0, jnp.zeros_like(q0)), (q_cmd, noise), unroll=unroll)
    return qp

def make(variant):
    m = sim_model(r, "impedance")
    if variant in ("current", "rollout_fused"):
        import bcjax.sim as bs
        def f(q, q0, k, s, fused=variant == "rollout_fused"):
            bs.fused_step = lambda: fused
            return rollout(r, q, k, sigma=s, horizon=T, q0=q0).qpos
        return f
    kw = dict(variant)
    def f(q, q0, k, s):
        qc = jnp.broadcast_to(q[:, None, :], (q.shape[0], T, 7))
        keys = jax.random.split(k, q.shape[0])
        return jax.vmap(lambda c, a, kk: lean_one(m, c, a, kk, s, **kw))(qc, q0, keys)
    return f

q = ready_commands(r, jax.random.PRNGKey(0), B)
q0 = jnp.clip(q + jnp.asarray(START_OFFSET, jnp.float32), r.q_min, r.q_max)
xt = fk(r, q)
variants = {"current": "current", "rollout_fused": "rollout_fused", "lean": {}, "lean_key_in_loop": {"noise_up_front": False},
            "lean_noEULERDAMP": {"eulerdamp": False}, "fused": {"fused": True}, "fused_unroll2": {"fused": True, "unroll": 2}, "lean_noED_unroll5": {"eulerdamp": False, "unroll": 5},
            "lean_remat": {"remat": True}, "fused_remat": {"fused": True, "remat": True}}
only = sys.argv[2].split(",") if len(sys.argv) > 2 else list(variants)
res = {}
ref = None
for name in only:
    f = make(variants[name])
    fwd = jax.jit(f)
    def loss(qq, k, f=f):
        qp = f(qq, q0, k, jnp.float32(0.5))
        return jnp.mean(jnp.sum((fk(r, qp) - xt[:, None]) ** 2, -1))
    g = jax.jit(jax.grad(loss))
    out = {}
    for tag, fn, args in (("fwd", fwd, (q, q0, jax.random.PRNGKey(1), jnp.float32(0.5))), ("grad", g, (q, jax.random.PRNGKey(1)))):
        t0 = time.perf_counter(); jax.block_until_ready(fn(*args)); comp = time.perf_counter() - t0
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter(); jax.block_until_ready(fn(*args)); ts.append(time.perf_counter() - t0)
        out[tag] = B * T / sorted(ts)[len(ts) // 2]
        out[tag + "_compile_s"] = comp
    qp = np.asarray(fwd(q, q0, jax.random.PRNGKey(1), jnp.float32(0.0)))
    if ref is None: ref = qp
    out["maxdiff_vs_first_rad"] = float(np.abs(qp - ref).max())
    qn = np.asarray(fwd(q, q0, jax.random.PRNGKey(1), jnp.float32(0.5)))
    out["noisy_mean"] = float(qn.mean())
    res[name] = out
    print(name, json.dumps(out), flush=True)
    if len(sys.argv) > 3:
        json.dump(res, open(sys.argv[3], "w"), indent=1)

"""One-call GPU probe for issue 16: FK, IK, training, seed sweeps and rollouts, written as JSON.

Run on the device machine (see the perf report) as
    PYTHONPATH=.perf python3 .perf/gpu_probe.py $OUT/gpu_probe.json [sections...]
Sections: fk ik train sweep rollout (default: all, in that order). The JSON is
rewritten after every section, so a run cut short keeps what it measured.
"""

import dataclasses
import importlib.util
import json
import subprocess
import sys
import time
import traceback
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import bcjax
from bcjax.bench.timing import time_jax
from bcjax.robot import default_robot, fk, fk_jac, fk_mjx, sample_q

OUT = Path(sys.argv[1])
SECTIONS = sys.argv[2:] or ["fk", "ik", "train", "sweep", "rollout"]
HERE = Path(__file__).resolve().parent
res = {"jax": jax.__version__, "devices": [str(d) for d in jax.devices()], "sections": SECTIONS}
try:
    res["nvidia_smi"] = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,clocks.sm,clocks.max.sm",
                                        "--format=csv,noheader"], capture_output=True, text=True).stdout.strip()
except Exception as e:  # noqa: BLE001
    res["nvidia_smi"] = repr(e)
robot = default_robot()
DIV = int(__import__("os").environ.get("PROBE_DIV", "1"))  # a local smoke test divides every size by this


def S(n: int) -> int:
    return max(n // DIV, 64)


def dump():
    OUT.write_text(json.dumps(res, indent=1, default=float) + "\n")


def log(*a):
    print(f"[{time.strftime('%H:%M:%S')}]", *a, flush=True)


def old_robot_module():
    """main's robot.py before the fused chain (einsum / batched 3x3 products), for the before figure."""
    spec = importlib.util.spec_from_file_location("old_robot", HERE / "old_robot.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["old_robot"] = mod
    spec.loader.exec_module(mod)
    return mod


def fusions(fn, *args) -> dict:
    hlo = jax.jit(fn).lower(*args).compile().as_text()
    entry = hlo[hlo.index("ENTRY"):]
    return {"entry_fusions": entry.count(" fusion("), "dots": hlo.count(" dot("), "custom_calls": entry.count("custom-call(")}


def sec_fk():
    r = res.setdefault("fk", {})
    old = old_robot_module()
    key = jax.random.PRNGKey(0)
    jfk, jold, jjac = jax.jit(fk), jax.jit(old.fk), jax.jit(fk_jac)
    for b in map(S, (1_000_000, 10_000_000, 50_000_000)):
        q = jax.block_until_ready(sample_q(robot, key, (b,)))
        sec, comp, x = time_jax(jfk, (robot, q), 20)
        r[f"fk_per_s_{b}"] = b / sec
        r[f"fk_GBps_{b}"] = b * 40 / sec / 1e9  # 28 B in + 12 B out a pose
        log("fk", b, f"{b / sec / 1e9:.2f} G/s")
        if b <= S(10_000_000):
            sec, _, xo = time_jax(jold, (robot, q), 10)
            r[f"old_fk_per_s_{b}"] = b / sec
            r[f"max_diff_old_vs_new_m_{b}"] = float(jnp.max(jnp.abs(xo - x)))
            sec, _, _ = time_jax(jjac, (robot, q), 10)
            r[f"fk_jac_per_s_{b}"] = b / sec
        if b == S(1_000_000):
            r["fk_hlo_1M"] = fusions(fk, robot, q)
            r["fk_jac_hlo_1M"] = fusions(fk_jac, robot, q)
            r["old_fk_hlo_1M"] = fusions(old.fk, robot, q)
            sec, comp, xm = time_jax(jax.jit(fk_mjx), (robot, q), 10)
            r["fk_mjx_per_s_1M"] = b / sec
            r["max_diff_vs_fk_mjx_m"] = float(jnp.max(jnp.abs(xm - x)))
            import mujoco
            m, d = robot.mj_model, mujoco.MjData(robot.mj_model)
            nm = min(2000, b)
            qn, xn = np.asarray(q[:nm], np.float64), np.asarray(x[:nm])
            ref = np.empty((nm, 3))
            for i in range(nm):
                d.qpos[:7] = qn[i]
                mujoco.mj_kinematics(m, d)
                ref[i] = d.site_xpos[robot.ee_site]
            r["max_diff_vs_cpu_mujoco_m"] = float(np.max(np.abs(ref - xn)))
        del q, x
    r["goal"] = "10G/s at 10M, 20G/s at 50M; 1e-6 m vs mjx / CPU MuJoCo"


def ik_figures(b, tag, r):
    q = sample_q(robot, jax.random.PRNGKey(1), (b,))
    x = jax.block_until_ready(fk(robot, q))
    sec, comp, out = time_jax(bcjax.ik_jit, (robot, x), 5)
    err = np.linalg.norm(np.asarray(fk(robot, out.q)) - np.asarray(x), axis=-1)
    qq = np.asarray(out.q)
    ok = (err <= 1e-4) & np.all((qq >= np.asarray(robot.q_min)) & (qq <= np.asarray(robot.q_max)), -1)
    r[f"{tag}ik_per_s_{b}"] = b / sec
    r[f"{tag}success_0.1mm_{b}"] = float(ok.mean())
    r[f"{tag}compile_s_{b}"] = comp
    log("ik", tag, b, f"{b / sec / 1e6:.2f} M/s", float(ok.mean()))


def sec_ik():
    r = res.setdefault("ik", {})
    import importlib
    bik = importlib.import_module("bcjax.ik")  # the module (bcjax.ik the attribute is the function)
    old = old_robot_module()
    new_jac = bik.fk_jac
    try:
        bik.fk_jac = old.fk_jac  # before: the einsum chain
        jax.clear_caches()
        for b in map(S, (100_000, 1_000_000)):
            ik_figures(b, "old_", r)
    finally:
        bik.fk_jac = new_jac
        jax.clear_caches()
    for b in map(S, (100_000, 1_000_000)):
        ik_figures(b, "", r)
    r["goal"] = "50M solves/s at 1M, 100% within 0.1 mm"


def load_ds():
    from bcjax.data import Dataset
    z = np.load(HERE / "data10k.npz")
    return Dataset(z["x"].astype(np.float32), z["q"].astype(np.float32))


def sec_train():
    r = res.setdefault("train", {})
    from bcjax.bench.train import _paper_state, _paper_train_config
    from bcjax.train import TrainConfig, make_chunk, make_optimizer, train
    ds = load_ds()
    x, q = jnp.asarray(ds.x[:9000]), jnp.asarray(ds.q[:9000])
    for prec in ("highest", "high"):
        cfg_t = dataclasses.replace(_paper_train_config(S(10_000)), net_precision=prec)
        opt = make_optimizer(cfg_t)
        state0 = _paper_state(robot, cfg_t, opt, 0)
        fn = make_chunk(cfg_t, 9000)
        key = jax.random.PRNGKey(1)
        t0 = time.perf_counter()
        comp = fn.lower(state0, key, x, q, robot).compile()
        r[f"paper_compile_s_{prec}"] = time.perf_counter() - t0
        times, losses = [], []
        for _ in range(3):
            st = jax.tree_util.tree_map(jnp.copy, state0)
            jax.block_until_ready(st)
            t0 = time.perf_counter()
            st, (loss, _, _) = comp(st, key, x, q, robot)
            jax.block_until_ready(st)
            times.append(time.perf_counter() - t0)
            losses.append(float(loss[-1]))
        r[f"paper_10k_epochs_s_{prec}"] = float(np.median(times))
        r[f"paper_final_loss_{prec}"] = losses[-1]
        log("paper train", prec, times, losses[-1])
    for prec in ("highest", "high"):
        cfg = TrainConfig(data="data10k", out="unused", epochs=S(10_000), log_every=S(1000), net_precision=prec)
        _, m = train(cfg, ds, robot, save=False)
        r[f"default_recipe_{prec}"] = m
        log("default recipe", prec, m)
    r["goal"] = "paper 10k epochs full batch 9k samples <= 0.5 s; held-out accuracy unchanged at 'high'"


def sec_sweep():
    r = res.setdefault("sweep", {})
    from bcjax.sweep import train_seeds
    from bcjax.train import TrainConfig
    ds = load_ds()
    for n, prec in ((16, "highest"), (64, "highest"), (64, "high")):
        n0, n = n, max(2, n // DIV)
        cfg = TrainConfig(data="data10k", out="unused", epochs=S(2000), log_every=S(500), net_precision=prec)
        out = train_seeds(cfg, range(n), ds, robot)
        med = float(np.median([m["val_task_err_median_mm"] for m in out.metrics]))
        r[f"N{n0}_{prec}"] = {"model_epochs_per_s": out.model_epochs_per_s, "train_s": out.train_s,
                             "first_chunk_s": out.first_chunk_s, "median_val_task_err_median_mm": med}
        log("sweep", n, prec, out.model_epochs_per_s, med)
    r["goal"] = "40k model-epochs/s"


def sec_rollout():
    r = res.setdefault("rollout", {})
    from bcjax.bench.rollout import ready_commands
    from bcjax.sde import SDEConfig, sde_loss
    from bcjax.sim import rollout
    batch, horizon = S(65_536), 50
    k_cmd, k_noise = jax.random.split(jax.random.PRNGKey(0))
    q_cmd = ready_commands(robot, k_cmd, batch)
    x_t = jax.block_until_ready(fk(robot, q_cmd))
    fwd = jax.jit(lambda q, k, s: rollout(robot, q, k, sigma=s, horizon=horizon).qpos)
    sec, comp, _ = time_jax(fwd, (q_cmd, k_noise, jnp.float32(0.5)), 5)
    r["steps_per_s"], r["compile_s"] = batch * horizon / sec, comp
    log("rollout fwd", batch * horizon / sec)
    scfg = SDEConfig(samples=1, horizon=horizon, sigma=0.5)
    grad = jax.jit(jax.grad(lambda q, k: sde_loss(robot, q, x_t, k, scfg)))
    sec, comp, g = time_jax(grad, (q_cmd, k_noise), 5)
    r["grad_steps_per_s"], r["grad_compile_s"] = batch * horizon / sec, comp
    r["grad_finite"] = bool(np.isfinite(np.asarray(g)).all())
    log("rollout grad", batch * horizon / sec)
    r["goal"] = "80M forward, 20M gradient steps/s at batch 65,536 (horizon 50)"


def fusion_kinds(fn, *args) -> list:
    hlo = jax.jit(fn).lower(*args).compile().as_text()
    entry = hlo[hlo.index("ENTRY"):]
    import re
    return re.findall(r"%([\w.-]+) = [^\n]*? fusion\(", entry)


def sec_fkvar():
    """FK layout variants on the GPU: where the split into several fusions comes from."""
    from bcjax.robot import _as_array, _chain_soa
    r = res.setdefault("fkvar", {})
    ch = robot.chain

    def v1(q):  # cos/sin of the whole (B, 7) array first, then columns
        c, s_ = jnp.cos(q), jnp.sin(q)
        x = _chain_soa(ch, [(c[..., i], s_[..., i]) for i in range(7)])[0]
        return jnp.stack([_as_array(v, q.shape[:-1], q.dtype) for v in x], -1)

    def v2(q):  # transpose to (7, B) rows, chain, transpose back
        qt = q.T
        x = _chain_soa(ch, [(jnp.cos(qt[i]), jnp.sin(qt[i])) for i in range(7)])[0]
        return jnp.stack(x, 0).T

    def v3(qt):  # structure of arrays in and out: (7, B) -> (3, B)
        x = _chain_soa(ch, [(jnp.cos(qt[i]), jnp.sin(qt[i])) for i in range(7)])[0]
        return jnp.stack(x, 0)

    def v4(qt):  # SoA, cos/sin of the whole (7, B) array first
        c, s_ = jnp.cos(qt), jnp.sin(qt)
        x = _chain_soa(ch, [(c[i], s_[i]) for i in range(7)])[0]
        return jnp.stack(x, 0)

    base = jax.jit(lambda q: fk(robot, q))
    for b in map(S, (10_000_000, 50_000_000)):
        q = jax.block_until_ready(sample_q(robot, jax.random.PRNGKey(0), (b,)))
        qt = jax.block_until_ready(q.T.copy())
        ref = None
        for name, f, arg in (("v0_fk", base, q), ("v1_cossin_first", v1, q), ("v2_transpose", v2, q),
                             ("v3_soa", v3, qt), ("v4_soa_cossin_first", v4, qt)):
            jf = jax.jit(f)
            sec, _, x = time_jax(jf, (arg,), 20)
            x = x if x.shape[-1] == 3 else x.T
            ref = x if ref is None else ref
            r[f"{name}_per_s_{b}"] = b / sec
            r[f"{name}_maxdiff_vs_v0_m_{b}"] = float(jnp.max(jnp.abs(x - ref)))
            if b == S(10_000_000):
                r[f"{name}_fusions"] = fusion_kinds(f, arg)
            log("fkvar", name, b, f"{b / sec / 1e9:.2f} G/s", len(r.get(f"{name}_fusions", [])))
            del x
        del q, qt


def _out(vals, batch, dtype, barrier):
    from bcjax.robot import _as_array
    a = [_as_array(v, batch, dtype) for v in vals]
    if barrier:  # keeps the chain out of the concatenate (whose emitter recomputes it per output column)
        a = jax.lax.optimization_barrier(a)
    return a


def fk_b(q, barrier=True, first=False):
    from bcjax.robot import _chain_soa
    if first:
        c, s_ = jnp.cos(q), jnp.sin(q)
        cs = [(c[..., i], s_[..., i]) for i in range(7)]
    else:
        cs = [(jnp.cos(q[..., i]), jnp.sin(q[..., i])) for i in range(7)]
    x = _chain_soa(robot.chain, cs)[0]
    return jnp.stack(_out(x, q.shape[:-1], q.dtype, barrier), -1)


def jac_b(robot_, q, barrier=True):
    from bcjax import robot as R
    x, _, origins, axes, batch, dtype = R._walk_chain(robot_, q)
    cols = [R._cross(a, [R._add(xe, -o) for xe, o in zip(x, orig)]) for a, orig in zip(axes, origins)]
    vals = _out(list(x) + [c[k] for k in range(3) for c in cols], batch, dtype, barrier)
    return jnp.stack(vals[:3], -1), jnp.stack([jnp.stack(vals[3 + 7 * k: 10 + 7 * k], -1) for k in range(3)], -2)


def sec_fkvar2():
    from bcjax.robot import _chain_soa
    r = res.setdefault("fkvar2", {})
    for b in map(S, (1_000_000, 10_000_000, 50_000_000)):
        q = jax.block_until_ready(sample_q(robot, jax.random.PRNGKey(0), (b,)))
        ref = jax.jit(lambda q: fk(robot, q))(q)
        for name, f in (("v0_fk", lambda q: fk(robot, q)), ("barrier", fk_b),
                        ("first_barrier", lambda q: fk_b(q, True, True)),
                        ("soa_out_3x_B", lambda q: tuple(_out(_chain_soa(
                            robot.chain, [(jnp.cos(q[..., i]), jnp.sin(q[..., i])) for i in range(7)])[0],
                            q.shape[:-1], q.dtype, False))),
                        ("jac_v0", lambda q: fk_jac(robot, q)), ("jac_barrier", lambda q: jac_b(robot, q))):
            if name.startswith("jac") and b > S(10_000_000):
                continue
            jf = jax.jit(f)
            sec, _, y = time_jax(jf, (q,), 20)
            y0 = jnp.stack(y, -1) if name.startswith("soa") else y[0] if isinstance(y, tuple) else y
            r[f"{name}_per_s_{b}"] = b / sec
            r[f"{name}_maxdiff_m_{b}"] = float(jnp.max(jnp.abs(y0 - ref)))
            if b == S(10_000_000):
                r[f"{name}_fusions"] = fusion_kinds(f, q)
            log("fkvar2", name, b, f"{b / sec / 1e9:.2f} G/s", len(r.get(f"{name}_fusions", [])))
            del y, y0
        del q, ref
    import importlib
    bik = importlib.import_module("bcjax.ik")
    new_jac = bik.fk_jac
    try:
        bik.fk_jac = jac_b
        jax.clear_caches()
        for b in map(S, (100_000, 1_000_000)):
            ik_figures(b, "barrier_", r)
    finally:
        bik.fk_jac = new_jac
        jax.clear_caches()


def sec_prec():
    """Held-out accuracy of 16 seeds at network precision 'highest' vs 'high' (default recipe, 10k epochs)."""
    r = res.setdefault("prec", {})
    from bcjax.sweep import train_seeds
    from bcjax.train import TrainConfig
    ds = load_ds()
    for prec in ("highest", "high"):
        cfg = TrainConfig(data="data10k", out="unused", epochs=S(10_000), log_every=S(2500), net_precision=prec)
        out = train_seeds(cfg, range(max(2, 16 // DIV)), ds, robot)
        med = [m["val_task_err_median_mm"] for m in out.metrics]
        mse = [m["val_joint_mse"] for m in out.metrics]
        r[prec] = {"val_task_err_median_mm_per_seed": med, "val_joint_mse_per_seed": mse,
                   "median_of_medians_mm": float(np.median(med)), "mean_mm": float(np.mean(med)),
                   "std_mm": float(np.std(med)), "median_joint_mse": float(np.median(mse)),
                   "model_epochs_per_s": out.model_epochs_per_s, "train_s": out.train_s}
        log("prec", prec, r[prec]["median_of_medians_mm"], r[prec]["std_mm"], out.model_epochs_per_s)


def sec_fkvar3():
    """sin/cos from multiplies, adds and selects (bench/probes/sincos.py), so that nothing in the chain is 'expensive'."""
    sys.path.insert(0, str(HERE))
    from sincos import sincos
    from bcjax import robot as R
    r = res.setdefault("fkvar3", {})
    xs = jnp.linspace(-50, 50, 2_000_001, dtype=jnp.float32)
    c, s_ = jax.jit(sincos)(xs)
    x64 = np.asarray(xs, np.float64)
    r["sincos_max_err"] = float(max(np.abs(np.asarray(c) - np.cos(x64)).max(), np.abs(np.asarray(s_) - np.sin(x64)).max()))

    def pfk(q, barrier):
        x = R._chain_soa(robot.chain, [sincos(q[..., i]) for i in range(7)])[0]
        if barrier:
            x = jax.lax.optimization_barrier(x)
        return jnp.stack(x, -1)

    def pjac(robot_, q):
        cs = [sincos(q[..., i]) for i in range(7)]
        x, _, origins, axes = R._chain_soa(robot_.chain, cs)
        cols = [R._cross(a, [R._add(xe, -o) for xe, o in zip(x, orig)]) for a, orig in zip(axes, origins)]
        vals = jax.lax.optimization_barrier([R._as_array(v, q.shape[:-1], q.dtype) for v in
                                             list(x) + [c[k] for k in range(3) for c in cols]])
        return jnp.stack(vals[:3], -1), jnp.stack([jnp.stack(vals[3 + 7 * k: 10 + 7 * k], -1) for k in range(3)], -2)

    for b in map(S, (1_000_000, 10_000_000, 50_000_000)):
        q = jax.block_until_ready(sample_q(robot, jax.random.PRNGKey(0), (b,)))
        ref = jax.jit(lambda q: fk(robot, q))(q)
        for name, f in (("lib_fk", lambda q: fk(robot, q)), ("poly", lambda q: pfk(q, False)),
                        ("poly_barrier", lambda q: pfk(q, True)), ("lib_jac", lambda q: fk_jac(robot, q)),
                        ("poly_jac_barrier", lambda q: pjac(robot, q))):
            if "jac" in name and b > S(10_000_000):
                continue
            jf = jax.jit(f)
            sec, _, y = time_jax(jf, (q,), 20)
            y0 = y[0] if isinstance(y, tuple) else y
            r[f"{name}_per_s_{b}"] = b / sec
            r[f"{name}_maxdiff_m_{b}"] = float(jnp.max(jnp.abs(y0 - ref)))
            if b == S(10_000_000):
                r[f"{name}_fusions"] = fusion_kinds(f, q)
            log("fkvar3", name, b, f"{b / sec / 1e9:.2f} G/s", len(r.get(f"{name}_fusions", [])))
            del y, y0
        del q, ref
    import importlib
    bik = importlib.import_module("bcjax.ik")
    new_jac = bik.fk_jac
    try:
        bik.fk_jac = pjac
        jax.clear_caches()
        for b in map(S, (100_000, 1_000_000)):
            ik_figures(b, "poly_", r)
    finally:
        bik.fk_jac = new_jac
        jax.clear_caches()


for s in SECTIONS:
    t0 = time.perf_counter()
    try:
        globals()[f"sec_{s}"]()
    except Exception:  # noqa: BLE001
        res.setdefault("errors", {})[s] = traceback.format_exc()[-3000:]
        log("ERROR in", s, traceback.format_exc()[-1500:])
    res.setdefault("section_s", {})[s] = time.perf_counter() - t0
    dump()
print(json.dumps({k: v for k, v in res.items() if k != "errors"}, indent=1, default=float))

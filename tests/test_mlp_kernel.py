"""bcjax.model.kernel: the fused imitation gradient against jax.grad of the XLA network, and training through it.

On this CPU the kernel runs through Pallas's interpreter: the same kernel body, evaluated with jax ops.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcjax.data.dataset import Dataset
from bcjax.model import kernel as mk
from bcjax.model import loss as bc_loss
from bcjax.model.network import fit_norm, init_params
from bcjax.robot.chain import sample_q
from bcjax.robot.kinematics import fk
from bcjax.train.config import TrainConfig
from bcjax.train.loop import train
from bcjax.train.sweep import train_seeds


@pytest.fixture(scope="module")
def samples(robot):
    """Targets and labels: 150 random configurations (not a multiple of any tile) and their hands."""
    q = sample_q(robot, jax.random.PRNGKey(3), (150,))
    return fk(robot, q), q


@pytest.mark.parametrize(
    "hidden, precision, tile, steps, accumulate",
    [
        ((64, 64, 64), "highest", 32, 1, "registers"),
        ((20, 33), "highest", 16, 3, "registers"),
        ((20, 33), "tf32x3", 32, 2, "registers"),
        ((20, 33), "tf32x3", 16, 3, "output"),
        ((64, 64, 64), "highest", 16, 2, "output"),
    ],
)
def test_loss_and_grad_equal_jax_grad(robot, samples, hidden, precision, tile, steps, accumulate):
    """The kernel's loss and gradient equal jax.value_and_grad of the mse term within 1e-5 relative,
    with normalisation, padded rows and widths that are not powers of two; with several tiles per
    program (steps; with tile 16 and 3 steps, 150 rows make a last program of one partial tile and two
    of padding only), their shares summed in registers or in the output block; also as three split
    products (tf32x3: on a CPU each is float32, so the sum misses only a_lo b_lo, ~2^-22 relative)."""
    x, q = samples
    norm = fit_norm(np.asarray(x), np.asarray(q))
    params = init_params(jax.random.PRNGKey(1), hidden, False, norm, robot.q_min, robot.q_max)

    def ref(net):
        return bc_loss.imitation_loss("mse", robot, {**params, "net": net}, x, q, task_weight=0.0)

    loss_ref, g_ref = jax.value_and_grad(ref)(params["net"])
    xn, t, w = mk.prepare(params["norm"], x, q, block=tile * steps)
    dims = mk.net_dims(params["net"])
    loss, g = mk.loss_and_grad(
        mk.pack(params["net"]),
        xn,
        t,
        w,
        dims=dims,
        n=len(x),
        tile=tile,
        steps=steps,
        precision=precision,
        accumulate=accumulate,
    )
    assert float(loss) == pytest.approx(float(loss_ref), rel=1e-5)
    got = dict(jax.tree_util.tree_leaves_with_path(mk.unpack(g, g_ref)))
    for name, leaf in jax.tree_util.tree_leaves_with_path(g_ref):
        scale = float(jnp.max(jnp.abs(leaf)))
        assert float(jnp.max(jnp.abs(got[name] - leaf))) <= 1e-5 * scale, jax.tree_util.keystr(name)
    # outside the layers the gradient is zero (the padding, the loss row), so Adam leaves those entries zero
    outside = np.asarray(g).copy()
    outside[np.asarray(mk.pack(jax.tree_util.tree_map(jnp.ones_like, params["net"]))) == 1.0] = 0.0
    assert np.all(outside == 0.0), "nonzero gradient outside the layers"


def test_pack_unpack_round_trip(robot):
    """pack places every layer (padded to powers of two >= 16) in one array with zeros elsewhere, and
    unpack restores it exactly, also inside an optax state."""
    import optax

    params = init_params(jax.random.PRNGKey(0), (20, 33), False, None, robot.q_min, robot.q_max)["net"]
    dims = mk.net_dims(params)
    assert dims == (16, 32, 64, 16)
    lay = mk.layout(dims)
    assert (lay.width, lay.rows, lay.bias_rows, lay.loss_row, lay.n_rows) == (
        64,
        (0, 16, 48),
        (112, 113, 114),
        115,
        116,
    )
    p = mk.pack(params)
    assert p.shape == (116, 64)
    total = sum(float(jnp.abs(a).sum()) for a in jax.tree_util.tree_leaves(params))
    assert float(jnp.abs(p).sum()) == pytest.approx(total, rel=1e-6)  # nothing but the layers
    assert bool(jnp.array_equal(p[16:36, :33], params["fc1"]["kernel"]))
    assert bool(jnp.array_equal(p[114, :7], params["out"]["bias"]))
    back = mk.unpack(p, params)
    assert all(
        bool(jnp.array_equal(a, b)) for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(params))
    )
    st = optax.adam(1e-3).init(params)
    st_p = mk.pack_tree(st)
    assert st_p[0].mu.shape == (116, 64) and st_p[0].count.shape == ()
    assert jax.tree_util.tree_structure(mk.unpack_tree(st_p, st)) == jax.tree_util.tree_structure(st)


@pytest.fixture(scope="module")
def paper_cfg():
    return TrainConfig(
        lr_schedule="constant",
        lr=1e-3,
        loss="mse",
        batch_size=0,
        epochs=40,
        log_every=20,
        prepare=False,
        normalize=True,
    )


def test_training_through_the_kernel_equals_xla(robot, samples, paper_cfg):
    """16 epochs of the paper's loop through the kernel, in two chunks, give the XLA path's parameters
    within 1e-5 and the same held-out metrics within 1e-4 relative.

    Not many more epochs: on this data Adam turns rounding into steps of the learning rate after about
    30 epochs (one ulp more in the kernel's inputs moves the parameters by 1e-3 at epoch 40, checked), so
    two float32 computations of the same gradient part there whatever the kernel does."""
    x, q = samples
    ds = Dataset(np.asarray(x), np.asarray(q))
    cfg = dataclasses.replace(paper_cfg, epochs=16, log_every=8)
    p_x, m_x = train(cfg, ds=ds, robot=robot, save=False)
    p_k, m_k = train(dataclasses.replace(cfg, net_kernel="pallas"), ds=ds, robot=robot, save=False)
    diff = max(
        float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(p_x), jax.tree_util.tree_leaves(p_k))
    )
    assert diff <= 1e-5
    moved = max(
        float(jnp.max(jnp.abs(a - b)))
        for a, b in zip(
            jax.tree_util.tree_leaves(p_x["net"]),
            jax.tree_util.tree_leaves(
                init_params(
                    jax.random.split(jax.random.PRNGKey(0))[0], (64, 64, 64), False, None, robot.q_min, robot.q_max
                )["net"]
            ),
        )
    )
    assert moved > 1e-3  # it trained: the comparison is not between two untouched initialisations
    assert m_k["val_task_err_median_mm"] == pytest.approx(m_x["val_task_err_median_mm"], rel=1e-4)


@pytest.mark.parametrize("precision", ["highest", "tf32x3"])
def test_seed_sweep_through_the_kernel(robot, samples, paper_cfg, precision, monkeypatch):
    """bcjax.train.sweep vmaps the kernel, with the many-models schedule (mk.steps_for: at tf32x3 up to 8 tiles
    a program, summed in the output block; 2 for 2 models): each seed equals the XLA sweep's within 1e-5."""
    x, q = samples
    ds = Dataset(np.asarray(x), np.asarray(q))
    cfg = dataclasses.replace(paper_cfg, epochs=20)
    a = train_seeds(cfg, seeds=(0, 1), ds=ds, robot=robot)
    calls, inner = [], mk.loss_and_grad
    monkeypatch.setattr(mk, "loss_and_grad", lambda *a, **kw: calls.append(kw["steps"]) or inner(*a, **kw))
    b = train_seeds(
        dataclasses.replace(cfg, net_kernel="pallas", net_precision=precision), seeds=(0, 1), ds=ds, robot=robot
    )
    assert set(calls) == {mk.steps_for(precision, 2)}, calls  # traced with the many-models schedule
    assert mk.steps_for("tf32x3", 2) == 2 and mk.steps_for("tf32x3", 64) == mk.STEPS_MANY["tf32x3"] == 8
    assert mk.steps_for("tf32x3", 1) == mk.STEPS["tf32x3"] and mk.steps_for("high", 64) == mk.STEPS["high"]
    for pa, pb in zip(a.params, b.params):
        assert (
            max(
                float(jnp.max(jnp.abs(u - v)))
                for u, v in zip(jax.tree_util.tree_leaves(pa), jax.tree_util.tree_leaves(pb))
            )
            <= 1e-5
        )


@pytest.mark.parametrize(
    "kw, pattern",
    [
        ({"loss": "task"}, "loss 'task'"),
        ({"loss": "mse", "lam": 1.0}, "lambda"),
        ({"loss": "mse", "net_precision": "default"}, "net_precision 'default'"),
        ({"net_kernel": "cuda"}, "net_kernel must be one of"),
    ],
)
def test_unsupported_configurations_raise(kw, pattern):
    """A configuration the kernel cannot train raises ValueError naming what is wrong."""
    kw = {"net_kernel": "pallas", **kw}
    with pytest.raises(ValueError, match=pattern):
        TrainConfig(batch_size=0, **kw)


def test_minibatches_raise_before_anything_is_written(robot, samples, paper_cfg, tmp_path):
    """Minibatches smaller than the training split raise at the start of train(), and --out stays absent."""
    x, q = samples
    out = tmp_path / "run"
    cfg = dataclasses.replace(paper_cfg, net_kernel="pallas", batch_size=32, out=str(out))
    with pytest.raises(ValueError, match="batch_size 32"):
        train(cfg, ds=Dataset(np.asarray(x), np.asarray(q)), robot=robot)
    assert not out.exists()


@pytest.mark.parametrize("precision, steps", [(p, 1) for p in mk.PRODUCTS] + [("tf32x3", 4), ("high", 2)])
def test_kernel_lowers_to_triton_for_cuda(robot, samples, precision, steps):
    """The kernel body passes Pallas's Triton lowering for CUDA (done here without a GPU): every op in it
    has a Triton rule, the loop over several tiles a program included (its shares summed in registers at
    "high", in the output block at "tf32x3": mk.ACCUMULATE), and the split of tf32x3's operands (``_split``)
    in it at tf32x3 only. Compiling the Triton IR to a GPU binary happens only on a GPU."""
    x, q = samples
    params = init_params(jax.random.PRNGKey(1), (64, 64, 64), False, None, robot.q_min, robot.q_max)
    xn, t, w = mk.prepare(params["norm"], x, q, block=mk.TILE * steps)
    dims = mk.net_dims(params["net"])
    fn = jax.jit(
        lambda net: mk.loss_and_grad(
            net, xn, t, w, dims=dims, n=len(x), precision=precision, steps=steps, interpret=False
        )
    )
    text = fn.trace(mk.pack(params["net"])).lower(lowering_platforms=("cuda",)).as_text()
    assert "__gpu$xla.gpu.triton" in text and "bcjax_mlp_grad" in text
    assert ("_split" in text) == (precision == "tf32x3")


@pytest.mark.parametrize(
    "kw, pattern",
    [
        ({"precision": "bf16"}, "precision must be one of"),
        ({"tile": 24}, "tile must be a power of two"),
        ({"steps": 0}, "steps must be a positive"),
        ({"accumulate": "smem"}, "accumulate must be one of"),
        ({"steps": 3}, r"multiple of tile x steps"),
    ],
)
def test_loss_and_grad_names_a_bad_argument(robot, samples, kw, pattern):
    """loss_and_grad raises ValueError naming the argument that is wrong."""
    x, q = samples
    params = init_params(jax.random.PRNGKey(1), (20, 33), False, None, robot.q_min, robot.q_max)
    xn, t, w = mk.prepare(params["norm"], x, q, block=16)
    with pytest.raises(ValueError, match=pattern):
        mk.loss_and_grad(mk.pack(params["net"]), xn, t, w, dims=mk.net_dims(params["net"]), n=len(x), **kw)


def test_bench_gpu_variants_run_and_agree(robot, samples):
    """bench train's GPU rows (TF32 and the fused kernel) run here too (TF32 is float32 on a CPU, the
    kernel interpreted): each gives a time, and the kernel's final loss equals the XLA loop's within 1e-5."""
    from bcjax.bench import train as bench_train

    x, q = samples
    res = bench_train._gpu_variants(robot, x, q, chunk=5, seed=0)
    assert all(res[f"{name}_s"] is not None for name, _ in bench_train.GPU_VARIANTS), res
    assert res["fused_final_loss"] == pytest.approx(res["xla_tf32_final_loss"], rel=1e-5)
    assert res["fused_tf32_final_loss"] == pytest.approx(res["fused_final_loss"], rel=1e-5)
    assert res["fused_tf32x3_final_loss"] == pytest.approx(res["fused_final_loss"], rel=1e-5)


def test_data_that_needs_the_task_loss_raises_before_anything_is_written(
    robot, samples, paper_cfg, tmp_path, monkeypatch
):
    """Where the data's preparation would train with the task loss (redundancy switches), the kernel's run
    raises naming --no-prepare, and --out stays absent."""
    from bcjax.data import audit

    x, q = samples
    ds = Dataset(np.asarray(x), np.asarray(q))
    monkeypatch.setattr(
        audit,
        "prepare_for_training",
        lambda d, r: (d, {"loss": "task", "task_weight": 100.0}, ["3 redundancy switches"]),
    )
    out = tmp_path / "run"
    cfg = dataclasses.replace(paper_cfg, net_kernel="pallas", prepare=True, out=str(out))
    with pytest.raises(ValueError, match=r"3 redundancy switches.*--no-prepare"):
        train(cfg, ds=ds, robot=robot)
    assert not out.exists()


def test_bench_seed_rows_run(robot, samples):
    """bench train's seed-sweep rows run here too (each variant two chunks of 2 epochs over 2 seeds): each
    gives a rate and a held-out error, and the fused kernel's error equals the XLA sweep's within 1e-4."""
    from bcjax.bench import train as bench_train

    x, q = samples
    res = bench_train._seed_rows(x, q, n_seeds=2, chunk=2)
    for name, _ in bench_train.SEED_VARIANTS:
        assert res[f"seeds_{name}_model_epochs_per_s"] > 0, (name, res)
    assert res["seeds_fused_tf32x3_val_task_err_median_mm"] == pytest.approx(
        res["seeds_xla_val_task_err_median_mm"], rel=1e-4
    )

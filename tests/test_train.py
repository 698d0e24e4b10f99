"""The network (bcjax.model), behavioural cloning (bcjax.train) and checkpoints (bcjax.model.checkpoint).

The 300-epoch paper run of the shared ``trained`` fixture backs the accuracy, limit and
checkpoint tests; each further training configuration here is its own XLA compile
(~2 s), so there are few of them and all use the shared 400-point dataset.
"""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PANDA_MD_Q_MAX, PANDA_MD_Q_MIN, TRAIN_EPOCHS, mj_site_pos

import bcjax.train
from bcjax._util import cli
from bcjax.data.dataset import Dataset
from bcjax.model import checkpoint
from bcjax.model.checkpoint import CheckpointError, dataset_hash, load_policy
from bcjax.model.network import architecture, fit_norm, init_params, policy
from bcjax.train.chunk import evaluate, imitation_loss, split
from bcjax.train.cli import parse_args
from bcjax.train.config import TrainConfig
from bcjax.train.loop import train

policy_jit = jax.jit(policy)


def _max_abs_diff(a, b) -> float:
    return max(jax.tree.leaves(jax.tree.map(lambda u, v: float(jnp.max(jnp.abs(u - v))), a, b)))


def _initial_params(cfg, ds, robot):
    """The parameters train starts from (recomputed: its key split, norm and init)."""
    tr, _ = split(ds, cfg.val_frac, cfg.seed)
    k_init, _ = jax.random.split(jax.random.PRNGKey(cfg.seed))
    return init_params(k_init, cfg.hidden, cfg.loss == "nll", fit_norm(tr.x, tr.q), robot.q_min, robot.q_max), tr


# -- accuracy ---------------------------------------------------------------------------


def test_training_reaches_accuracy(robot, trained):
    """300 paper epochs on 400 targets: held-out median task error < 15 mm (8.6 measured), untrained > 100 mm."""
    cfg, ds, m = trained["cfg"], trained["ds"], trained["metrics"]
    p0, tr = _initial_params(cfg, ds, robot)
    _, va = split(ds, cfg.val_frac, cfg.seed)
    untrained = evaluate(robot, p0, va)
    assert untrained["val_task_err_median_mm"] > 100.0  # 249 measured
    assert m["val_task_err_median_mm"] < 15.0
    assert m["val_task_err_p95_mm"] < 35.0  # 18.5 measured
    assert m["val_joint_mse"] < 5e-4  # 1e-4 measured, untrained 0.045
    assert m["n_train"] == 360 and m["n_val"] == 40
    # The loss fell by far more than 100x from the untrained model's (0.045 -> 1.6e-4 measured).
    loss0 = float(imitation_loss(cfg, robot, p0, tr.x, tr.q))
    losses = [r["loss"] for r in trained["log"]]
    assert [r["epoch"] for r in trained["log"]] == [100, 200, 300]
    assert losses[-1] < 0.01 * loss0
    assert losses[-1] < losses[0]


def test_reported_task_error_matches_mujoco(mj_model, trained):
    """The reported held-out task errors equal |MuJoCo fk(pi(x)) - x| recomputed in float64 (1e-3 mm)."""
    cfg, ds, m = trained["cfg"], trained["ds"], trained["metrics"]
    _, va = split(ds, cfg.val_frac, cfg.seed)
    q = np.asarray(policy_jit(trained["params"], va.x))
    err_mm = 1e3 * np.linalg.norm(mj_site_pos(mj_model, q) - va.x, axis=-1)
    assert m["val_task_err_median_mm"] == pytest.approx(np.median(err_mm), abs=1e-3)
    assert m["val_task_err_max_mm"] == pytest.approx(err_mm.max(), abs=1e-3)
    assert m["val_joint_mse"] == pytest.approx(np.mean((q - va.q) ** 2), rel=1e-4)


def test_split_is_seeded_partition(trained):
    """split is a seeded partition: disjoint, complete, 10% held out, the same for the same seed."""
    ds = trained["ds"]
    tr, va = split(ds, 0.1, 0)
    tr2, va2 = split(ds, 0.1, 0)
    _, va3 = split(ds, 0.1, 1)
    np.testing.assert_array_equal(va.x, va2.x)
    assert not np.array_equal(va.x, va3.x)
    assert len(va.x) == 40 and len(tr.x) == 360
    both = np.concatenate([tr.x, va.x])
    assert len(np.unique(both, axis=0)) == len(ds.x)


def test_training_keeps_norm_and_limits(robot, trained):
    """Training leaves the normalisation statistics and joint limits stored in the params unchanged."""
    cfg, ds, p = trained["cfg"], trained["ds"], trained["params"]
    tr, _ = split(ds, cfg.val_frac, cfg.seed)
    norm = fit_norm(tr.x, tr.q)
    np.testing.assert_array_equal(p["limits"]["q_min"], robot.q_min)
    np.testing.assert_array_equal(p["limits"]["q_max"], robot.q_max)
    for k, v in norm.items():
        np.testing.assert_allclose(p["norm"][k], v, rtol=1e-6, atol=0, err_msg=f"norm {k} was trained")


def test_training_leaves_robot_usable(robot, trained):
    """train does not donate (delete) the caller's robot arrays."""
    assert not robot.q_min.is_deleted() and not robot.q_max.is_deleted()
    np.testing.assert_array_equal(np.asarray(robot.q_min), np.float32(robot.mj_model.jnt_range[:7, 0]))


# -- the policy ---------------------------------------------------------------------------


def test_policy_inside_limits_far_outside_workspace(robot, trained):
    """Targets up to +-5 m away (and the origin) still give joint angles inside the limits."""
    g = np.linspace(-5.0, 5.0, 11)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    q = np.asarray(policy_jit(trained["params"], x))
    assert q.shape == (len(x), 7) and np.isfinite(q).all()
    assert np.all(q >= np.asarray(robot.q_min)) and np.all(q <= np.asarray(robot.q_max))
    assert np.all(q >= PANDA_MD_Q_MIN - 1e-6) and np.all(q <= PANDA_MD_Q_MAX + 1e-6)
    at_limit = (q == np.asarray(robot.q_min)) | (q == np.asarray(robot.q_max))
    assert at_limit.any()  # far targets do push the unclipped output past the limits


@pytest.fixture(scope="module")
def x_points(trained):
    """12 held-out targets (12, 3) [m]."""
    _, va = split(trained["ds"], 0.1, 0)
    return jnp.asarray(va.x[:12])


def test_policy_jit_and_vmap_match_eager(trained, x_points):
    """policy under jit and under vmap equals the eager batched call (1e-6 rad)."""
    p = trained["params"]
    eager = np.asarray(policy(p, x_points))
    np.testing.assert_allclose(policy_jit(p, x_points), eager, atol=1e-6, rtol=0)
    np.testing.assert_allclose(jax.vmap(lambda x: policy(p, x))(x_points), eager, atol=1e-6, rtol=0)
    np.testing.assert_allclose(jax.vmap(policy, in_axes=(None, 0))(p, x_points), eager, atol=1e-6, rtol=0)


@pytest.mark.parametrize("batch", [(), (12,), (3, 4)])
def test_policy_batch_shapes(trained, x_points, batch):
    """Leading batch shapes (), (N,), (A, B) give (..., 7) equal to the flat batch (1e-6 rad)."""
    p = trained["params"]
    flat = np.asarray(policy(p, x_points))
    n = int(np.prod(batch, dtype=int))
    x = x_points[:n].reshape(batch + (3,)) if batch else x_points[0]
    q = np.asarray(policy(p, x))
    assert q.shape == batch + (7,)
    np.testing.assert_allclose(q.reshape(-1, 7), flat[: max(n, 1)], atol=1e-6, rtol=0)


@pytest.mark.parametrize("shape", [(4,), (2, 2), (5, 6), ()])
def test_policy_wrong_last_dim_raises(trained, shape):
    """An input whose last dimension is not 3 raises ValueError."""
    with pytest.raises(ValueError, match=r"must have shape \(\.\.\., 3\)"):
        policy(trained["params"], jnp.zeros(shape))


def test_policy_grad_matches_finite_differences(trained, x_points):
    """jax.grad of w . pi(x) w.r.t. x is finite and equals central differences (h 1e-4 m, 1e-2 rel)."""
    p = trained["params"]
    w = jnp.asarray(np.random.default_rng(0).normal(size=7), jnp.float32)
    f = jax.jit(lambda x: jnp.dot(policy(p, x), w))
    g = jax.jit(jax.grad(lambda x: jnp.dot(policy(p, x), w)))
    # The net is piecewise linear: h = 1e-3 m crosses ReLU kinks (8% off at one of 12 points),
    # h = 1e-4 m does not and stays well above float32 noise.
    h = 1e-4
    worst = 0.0
    for x in x_points[:4]:
        gx = np.asarray(g(x))
        assert np.isfinite(gx).all() and np.abs(gx).max() > 0
        fd = np.array([(float(f(x + h * e)) - float(f(x - h * e))) / (2 * h) for e in np.eye(3, dtype=np.float32)])
        worst = max(worst, np.abs(fd - gx).max() / np.abs(gx).max())
    assert worst < 1e-2  # <= 1.4e-3 measured on 12 held-out targets


def test_policy_grad_wrt_params_is_finite(trained, x_points):
    """jax.grad of a task loss w.r.t. the network parameters is finite and not all zero."""
    p = trained["params"]
    g = jax.grad(lambda net: jnp.sum(policy({**p, "net": net}, x_points) ** 2))(p["net"])
    leaves = [np.asarray(a) for a in jax.tree.leaves(g)]
    assert all(np.isfinite(a).all() for a in leaves)
    assert max(np.abs(a).max() for a in leaves) > 0


# -- architecture and initialisation ------------------------------------------------------


def test_default_architecture_is_paper_mlp(trained):
    """Default network: 3 -> 64 -> 64 -> 64 -> 7, no log-std head, in fresh and trained params."""
    shapes = {"fc0": (3, 64), "fc1": (64, 64), "fc2": (64, 64), "out": (64, 7)}
    for p in (init_params(jax.random.PRNGKey(0), q_min=-np.ones(7), q_max=np.ones(7)), trained["params"]):
        assert set(p["net"]) == set(shapes)
        for name, (fan_in, fan_out) in shapes.items():
            assert p["net"][name]["kernel"].shape == (fan_in, fan_out)
            assert p["net"][name]["bias"].shape == (fan_out,)
        assert architecture(p) == ((64, 64, 64), False)
    assert trained["cfg"].hidden == (64, 64, 64)


def test_init_is_pytorch_default():
    """Weights and biases of a layer with fan_in f are uniform on +-1/sqrt(f) (PyTorch nn.Linear)."""
    p = init_params(jax.random.PRNGKey(3), q_min=-np.ones(7), q_max=np.ones(7))["net"]
    for name, fan_in in (("fc0", 3), ("fc1", 64), ("fc2", 64), ("out", 64)):
        bound = 1.0 / np.sqrt(fan_in)
        for kind in ("kernel", "bias"):
            a = np.asarray(p[name][kind])
            assert np.abs(a).max() <= bound, (name, kind)
        w = np.asarray(p[name]["kernel"]).ravel()
        if w.size >= 1000:  # uniform on +-b: std b/sqrt(3), and values reach the bound
            assert w.std() == pytest.approx(bound / np.sqrt(3), rel=0.05)
            assert np.abs(w).max() > 0.98 * bound


# -- other losses -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nll_run(robot, trained):
    """loss='nll', 200 epochs, log every 100: (params, metrics, log)."""
    log = []
    cfg = TrainConfig(out="unused", epochs=200, loss="nll")
    params, metrics = train(cfg, trained["ds"], robot, progress_fn=log.append, save=False)
    return params, metrics, log


def test_nll_has_log_std_head(nll_run):
    """loss='nll' adds a log-std head of 7 outputs beside the mean head."""
    params, _, _ = nll_run
    assert architecture(params) == ((64, 64, 64), True)
    assert params["net"]["log_std"]["kernel"].shape == (64, 7)


def test_nll_std_tracks_the_residuals(robot, nll_run, trained):
    """The learned std of loss='nll' matches the held-out residuals: per joint, exp(log_std) is within
    3x of the rms of (q - mean) (a NLL without the log-std term would drive the std to 0 or leave it at 1).

    Joint 7 turns the flange about its own axis and does not move the hand origin, so the IK holds it
    at the rest angle for every target: its residual is float32 noise (~1e-5 rad), and only a std
    that small is asked of it."""
    from bcjax.model.network import apply_net

    params = nll_run[0]
    ds = trained["ds"]
    mean, log_std = apply_net(params, ds.x)
    rms = np.sqrt(np.mean((np.asarray(mean) - ds.q) ** 2, axis=0))
    std = np.exp(np.asarray(log_std)).mean(axis=0)
    moving = ds.q.std(axis=0) > 1e-3
    assert moving[:6].all() and not moving[6], ds.q.std(axis=0)
    ratio = std[moving] / rms[moving]
    assert np.all((ratio > 1 / 3) & (ratio < 3)), ratio
    assert std[6] < 1e-4, std


def test_nll_loss_finite_and_decreasing(nll_run):
    """loss='nll' on the IK dataset: the logged Gaussian NLL is finite and decreases; val metrics finite."""
    _, metrics, log = nll_run
    losses = [r["loss"] for r in log]
    assert np.isfinite(losses).all(), losses
    assert losses[-1] < losses[0]
    assert np.isfinite(metrics["val_task_err_median_mm"])


def test_task_loss_is_mse_plus_weighted_fk_error(robot, mj_model, trained):
    """imitation_loss('task') - imitation_loss('mse') equals task_weight x mean |fk(clip(pi)) - x|^2, fk by CPU MuJoCo."""
    ds, params = trained["ds"], trained["params"]
    x, q = ds.x[:64], ds.q[:64]
    cfg_t, cfg_m = TrainConfig(loss="task", task_weight=37.0), TrainConfig(loss="mse")
    diff = float(imitation_loss(cfg_t, robot, params, x, q)) - float(imitation_loss(cfg_m, robot, params, x, q))
    q_hat = np.clip(np.asarray(policy(params, x)), PANDA_MD_Q_MIN, PANDA_MD_Q_MAX)
    ref = 37.0 * np.mean(np.sum((mj_site_pos(mj_model, q_hat) - x) ** 2, -1))
    assert diff == pytest.approx(ref, rel=1e-3)


def test_task_loss_beats_mse_in_task_space(robot, trained):
    """Fine-tuning the trained policy at equal settings, loss='task' (weight 1000) ends with a held-out task
    error below 0.97x that of MSE alone (measured 0.91x; the task term switched off gives equal figures, 1.0x)."""
    base = dict(out="unused", epochs=200, lr=3e-4, lr_schedule="constant", init_from=str(trained["out"]))
    _, m_task = train(TrainConfig(loss="task", task_weight=1000.0, **base), trained["ds"], robot, save=False)
    _, m_mse = train(TrainConfig(loss="mse", **base), trained["ds"], robot, save=False)
    assert m_task["val_task_err_median_mm"] < 0.97 * m_mse["val_task_err_median_mm"], (m_task, m_mse)


def test_normalize_false_trains_in_raw_units(robot, trained):
    """normalize=False stores the identity normalisation and still lowers the loss."""
    log = []
    params, _ = train(
        TrainConfig(out="unused", epochs=200, normalize=False), trained["ds"], robot, progress_fn=log.append, save=False
    )
    np.testing.assert_array_equal(np.asarray(params["norm"]["x_mean"]), 0.0)
    np.testing.assert_array_equal(np.asarray(params["norm"]["x_std"]), 1.0)
    np.testing.assert_array_equal(np.asarray(params["norm"]["q_std"]), 1.0)
    assert log[-1]["loss"] < 0.5 * log[0]["losses"][0]


def test_init_from_starts_where_the_checkpoint_ended(robot, trained, tmp_path):
    """--init-from a trained checkpoint starts at its accuracy (first loss near its final one), far below a fresh start."""
    log, fresh = [], []
    base = dict(epochs=10, log_every=10, lr=1e-5, lr_schedule="constant")
    train(
        TrainConfig(out=str(tmp_path / "ft"), init_from=str(trained["out"]), **base),
        trained["ds"],
        robot,
        progress_fn=log.append,
        save=False,
    )
    train(TrainConfig(out="unused", **base), trained["ds"], robot, progress_fn=fresh.append, save=False)
    first = float(log[0]["losses"][0])
    assert first < 0.05 * float(fresh[0]["losses"][0])
    assert log[-1]["val_task_err_median_mm"] < 1.2 * trained["metrics"]["val_task_err_median_mm"]


# -- checkpoints --------------------------------------------------------------------------


def test_checkpoint_round_trip(trained, x_points):
    """load_policy(out)(x) equals policy(params, x) of the params train returned, bitwise."""
    pi = load_policy(trained["out"])
    assert _max_abs_diff(pi.params, trained["params"]) == 0.0
    q = np.asarray(pi(x_points))
    np.testing.assert_array_equal(q, np.asarray(policy_jit(trained["params"], x_points)))
    np.testing.assert_allclose(q, np.asarray(policy(trained["params"], x_points)), atol=1e-6, rtol=0)


def test_checkpoint_meta_and_config(trained):
    """meta.json holds the dataset hash, epochs done and the metrics; config.json the TrainConfig."""
    out, ds = trained["out"], trained["ds"]
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json",
        "manifest.json",
        "meta.json",
        "opt_state.msgpack",
        "params.msgpack",
    ]
    meta = json.loads((out / "meta.json").read_text())
    assert meta["dataset_sha256"] == dataset_hash(ds.x, ds.q)
    assert meta["epochs_done"] == TRAIN_EPOCHS
    assert meta["metrics"]["val_task_err_median_mm"] == pytest.approx(
        trained["metrics"]["val_task_err_median_mm"], rel=1e-12
    )
    config = json.loads((out / "config.json").read_text())
    assert cli.from_dict(TrainConfig, config) == trained["cfg"]
    # No temporary directories left beside the checkpoint.
    assert [p.name for p in out.parent.iterdir()] == [out.name]


def test_dataset_hash_is_content_hash(trained):
    """dataset_hash is the float32 content: same for a copy, different for a one-ulp change."""
    ds = trained["ds"]
    h = dataset_hash(ds.x, ds.q)
    assert dataset_hash(ds.x.astype(np.float64), ds.q.copy()) == h
    q = ds.q.copy()
    q[5, 3] = np.nextafter(q[5, 3], np.float32(0))
    assert dataset_hash(ds.x, q) != h


@pytest.fixture
def ckpt_copy(trained, tmp_path):
    """A copy of the trained checkpoint directory that a test may damage."""
    dst = tmp_path / "ckpt"
    shutil.copytree(trained["out"], dst)
    return dst


def _damage(path, how):
    if how == "missing_dir":
        shutil.rmtree(path)
    elif how == "no_params":
        (path / "params.msgpack").unlink()
    elif how == "no_config":
        (path / "config.json").unlink()
    elif how == "random_params":
        (path / "params.msgpack").write_bytes(np.random.default_rng(0).bytes(512))
    elif how == "truncated_params":
        b = (path / "params.msgpack").read_bytes()
        (path / "params.msgpack").write_bytes(b[: len(b) // 2])
    elif how == "foreign_params":
        from flax import serialization

        (path / "params.msgpack").write_bytes(serialization.msgpack_serialize({"a": np.ones(3)}))
    elif how == "corrupt_config":
        (path / "config.json").write_text('{"epochs": 3')
    elif how == "corrupt_meta":
        (path / "meta.json").write_bytes(b"\xff\xfe\x00garbage")


DAMAGE = {
    "missing_dir": r"checkpoint directory not found",
    "no_params": r"not a complete checkpoint: params.msgpack is missing",
    "no_config": r"not a complete checkpoint: config.json is missing",
    "random_params": r"params.msgpack (is corrupt|does not hold bcjax policy parameters)",
    "truncated_params": r"params.msgpack (is corrupt|does not hold bcjax policy parameters)",
    "foreign_params": r"params.msgpack does not hold bcjax policy parameters",
    "corrupt_config": r"config.json is corrupt",
    "corrupt_meta": r"meta.json is corrupt",
}


@pytest.mark.parametrize("how", sorted(DAMAGE))
def test_bad_checkpoint_raises(ckpt_copy, how):
    """A missing, incomplete or corrupt checkpoint raises CheckpointError saying which file and why."""
    _damage(ckpt_copy, how)
    with pytest.raises(CheckpointError, match=DAMAGE[how]) as e:
        load_policy(ckpt_copy)
    assert str(ckpt_copy) in str(e.value)
    assert isinstance(e.value, ValueError)  # callers catching ValueError (train.main) see it too


@pytest.mark.parametrize(
    "change, pattern",
    [
        ({"hidden": (32, 32)}, r"config differs in .*'hidden'"),
        ({"loss": "task"}, r"config differs in .*'loss'"),
        ({"batch_size": 60}, r"config differs in .*'batch_size'"),
        ({"dataset": "other"}, r"trained on another dataset"),
        ({"epochs": TRAIN_EPOCHS}, r"already has 300 epochs"),
    ],
    ids=["hidden", "loss", "batch_size", "dataset", "no_more_epochs"],
)
def test_resume_mismatch_raises(robot, trained, ckpt_copy, change, pattern):
    """Resuming with another architecture, loss, batching or dataset (or no new epochs) raises CheckpointError."""
    change = dict(change)
    ds = trained["ds"]
    if change.pop("dataset", None):
        q = ds.q.copy()
        q[0, 0] += 1e-3
        ds = Dataset(ds.x, q)
    cfg = dataclasses.replace(trained["cfg"], out=str(ckpt_copy), resume=True, epochs=TRAIN_EPOCHS + 100)
    cfg = dataclasses.replace(cfg, **change)
    with pytest.raises(CheckpointError, match=pattern):
        train(cfg, ds, robot, save=False)


def test_resume_without_opt_state_raises(robot, trained, ckpt_copy):
    """Resuming a checkpoint that lacks opt_state.msgpack raises CheckpointError."""
    (ckpt_copy / "opt_state.msgpack").unlink()
    cfg = dataclasses.replace(trained["cfg"], out=str(ckpt_copy), resume=True, epochs=TRAIN_EPOCHS + 100)
    with pytest.raises(CheckpointError, match="opt_state.msgpack: cannot resume"):
        train(cfg, trained["ds"], robot, save=False)


def test_init_from_architecture_mismatch_raises(robot, trained, tmp_path):
    """init_from a checkpoint of another architecture raises CheckpointError naming both."""
    cfg = TrainConfig(out=str(tmp_path / "ft"), epochs=10, hidden=(32, 32), init_from=str(trained["out"]))
    with pytest.raises(CheckpointError, match=r"has architecture \(\(64, 64, 64\), False\).*\(\(32, 32\), False\)"):
        train(cfg, trained["ds"], robot, save=False)


E1, E2 = 100, 100  # E1 a multiple of log_every (100)


def _resume_vs_straight(robot, ds, tmp_path, batch_size):
    """Params of E1 then a resume to E1 + E2 epochs, and of one run of E1 + E2, plus the meta."""
    base = TrainConfig(out=str(tmp_path / "r"), lr_schedule="constant", batch_size=batch_size)
    train(dataclasses.replace(base, epochs=E1), ds, robot)
    p_resumed, _ = train(dataclasses.replace(base, epochs=E1 + E2, resume=True), ds, robot)
    meta = json.loads((tmp_path / "r" / "meta.json").read_text())
    p_straight, _ = train(dataclasses.replace(base, out=str(tmp_path / "s"), epochs=E1 + E2), ds, robot, save=False)
    return p_resumed, p_straight, meta


def test_resume_full_batch_equals_one_run(robot, trained, tmp_path):
    """Full batch: E1 epochs + resume to E1 + E2 gives the parameters of one E1 + E2 run, bitwise."""
    p_resumed, p_straight, meta = _resume_vs_straight(robot, trained["ds"], tmp_path, batch_size=0)
    assert meta["epochs_done"] == E1 + E2
    assert _max_abs_diff(p_resumed, p_straight) == 0.0


def test_resume_minibatch_equals_one_run(robot, trained, tmp_path):
    """Minibatches (3 per epoch, shuffled by the epoch keys): resume reproduces one uninterrupted run (1e-6)."""
    p_resumed, p_straight, meta = _resume_vs_straight(robot, trained["ds"], tmp_path, batch_size=120)
    assert meta["epochs_done"] == E1 + E2
    # Same epochs, same data, same seed: only the shuffling keys could differ.
    assert _max_abs_diff(p_resumed, p_straight) < 1e-6


# -- command line and config --------------------------------------------------------------


def test_main_missing_data_exits(tmp_path, capsys):
    """python -m bcjax.train with a missing --data file exits non-zero naming the file."""
    missing = tmp_path / "nope.npz"
    with pytest.raises(SystemExit) as e:
        bcjax.train.main(["--data", str(missing), "--out", str(tmp_path / "run"), "--epochs", "10"])
    assert e.value.code not in (0, None)
    assert "dataset not found" in str(e.value.code) and str(missing) in str(e.value.code)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"loss": "mae"}, "loss must be one of"),
        ({"lr_schedule": "linear"}, "lr_schedule must be"),
        ({"epochs": 0}, "epochs and log_every must be positive"),
        ({"log_every": 0}, "epochs and log_every must be positive"),
        ({"hidden": (64, 0)}, "hidden widths must be positive"),
        ({"val_frac": 1.0}, r"val_frac must be in \(0, 1\)"),
        ({"net_precision": "tf32"}, "net_precision must be one of"),
        ({"refine": -1}, r"refine must be an integer number of steps in 0\.\.20"),
        ({"refine": 21}, r"refine must be an integer number of steps in 0\.\.20"),
        ({"refine": 1.5}, "refine must be an integer"),
        ({"sde_smooth": -1e-4}, "sde_smooth must be >= 0"),
        ({"sde_smooth": float("nan")}, "sde_smooth"),
        ({"sde_smooth": 1e-3, "lam": 0.0}, "sde_smooth regularises the SDE term's postures: it needs lam > 0"),
    ],
)
def test_train_config_rejects_bad_values(kwargs, pattern):
    """TrainConfig raises ValueError for an unknown loss or schedule, non-positive sizes, a refine count
    outside 0..20 and a negative or non-finite continuity weight."""
    with pytest.raises(ValueError, match=pattern):
        TrainConfig(**kwargs)


def test_parse_args_builds_config():
    """CLI flags map one to one onto TrainConfig fields."""
    cfg = parse_args(["--hidden", "32,32", "--loss", "nll", "--epochs", "10"])
    assert cfg == TrainConfig(hidden=(32, 32), loss="nll", epochs=10)
    cfg = parse_args(
        [
            "--lam",
            "5",
            "--sde-batch",
            "4",
            "--no-normalize",
            "--resume",
            "--lr-schedule",
            "constant",
            "--lr",
            "3e-4",
            "--init-from",
            "runs/x",
            "--data",
            "d.json",
        ]
    )
    assert cfg == TrainConfig(
        lam=5.0,
        sde_batch=4,
        normalize=False,
        resume=True,
        lr_schedule="constant",
        lr=3e-4,
        init_from="runs/x",
        data="d.json",
    )
    assert parse_args([]) == TrainConfig()


@pytest.mark.parametrize(
    "argv", [["--loss", "mae"], ["--hidden", "64,x"], ["--hidden", "0,4"], ["--epochs", "0"], ["--lr-schedule", "step"]]
)
def test_parse_args_rejects_bad_flags(argv, capsys):
    """Bad flag values exit with status 1 and a message."""
    with pytest.raises(SystemExit) as e:
        parse_args(argv)
    assert e.value.code == 1
    assert "error" in capsys.readouterr().err


def test_checkpoint_error_is_raised_for_missing_policy(tmp_path):
    """load_policy of a path that was never written tells the user how to make one."""
    with pytest.raises(CheckpointError, match="make train"):
        checkpoint.load_policy(tmp_path / "never")

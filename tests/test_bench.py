"""bcjax.bench: the shared timing and statistics helpers against known work, and every target at tiny sizes."""

import bcjax  # noqa: F401, I001  (first: sets XLA_FLAGS before jax starts)

import json
import time

import jax
import numpy as np
import pytest

from bcjax import bench
from bcjax._util import cli
from bcjax._util import timing
from bcjax.bench import report
from bcjax.bench.config import Config
from bcjax._util.stats import error_stats_mm


def test_median_time_of_a_known_sleep():
    """median_time of a 20 ms sleep is 20 ms within 25% (it reports the median, not the sum or the first call)."""
    calls = []

    def sleep():
        calls.append(1)
        time.sleep(0.02 if len(calls) > 1 else 0.2)  # a slow first call must not move the median

    sec = timing.median_time(sleep, repeats=5)
    assert len(calls) == 5
    assert 0.02 <= sec < 0.025


def test_median_time_budget_stops_early():
    """With a budget, median_time stops after the call that spends it (at least one call)."""
    calls = []
    timing.median_time(lambda: (calls.append(1), time.sleep(0.03)), repeats=50, budget_s=0.05)
    assert 2 <= len(calls) <= 3


def test_time_jax_excludes_compile_and_blocks():
    """time_jax times steady calls of an async JAX function: a known 10 ms host sleep inside gives ~10 ms."""
    import jax
    import jax.numpy as jnp

    def work(x):
        time.sleep(0.01)  # known work on the host, inside the call
        return jnp.sin(x).block_until_ready()

    sec, compile_s, out = timing.time_jax(work, (jnp.ones(8),), repeats=3)
    assert 0.01 <= sec < 0.014 and compile_s >= 0.0
    np.testing.assert_allclose(np.asarray(out), np.sin(1.0), rtol=1e-6)
    f = jax.jit(lambda x: x * 2)
    sec, _, out = timing.time_jax(f, (jnp.arange(4.0),), repeats=2)
    assert sec > 0 and out.tolist() == [0.0, 2.0, 4.0, 6.0]


def test_latencies_of_a_known_sleep():
    """latencies_us of a 2 ms sleep has a median of 2000 us within 25%, and latency_figures names its keys."""
    us = timing.latencies_us(lambda: time.sleep(0.002), 10)
    assert us.shape == (10,) and 2000 <= np.median(us) < 2500
    figs = timing.latency_figures("x_", us)
    assert set(figs) == {"x_latency_us_median", "x_latency_us_p99"}


def test_error_stats_of_known_distances():
    """error_stats_mm reports mean, median, p95 and max of known distances in mm, exactly."""
    s = error_stats_mm(np.arange(101) * 1e-3, "e_")  # 0..100 mm
    assert s == {
        "e_mean_mm": pytest.approx(50.0),
        "e_median_mm": pytest.approx(50.0),
        "e_p95_mm": pytest.approx(95.0),
        "e_max_mm": pytest.approx(100.0),
    }
    assert np.isnan(error_stats_mm([1e-3, np.nan])["mean_mm"])
    with pytest.raises(ValueError, match="no distances"):
        error_stats_mm([])


def test_clean_and_markdown():
    """report.clean rounds to 4 significant digits and maps non-finite to None; markdown has one table per target
    and names the command in its header."""
    c = report.clean({"a": np.float32(1.23456789), "b": float("nan"), "c": [np.int64(3)], "d": {"e": True}})
    assert c == {"a": 1.235, "b": None, "c": [3], "d": {"e": True}}
    md = report.to_markdown({"fk": {"fk_per_s": 12345.0, "rows": [{"batch": 1, "x": 2}]}}, "python -m bcjax.bench fk")
    assert "## fk" in md and "| fk_per_s | 12,345 |" in md and "### fk: rows" in md
    assert "`python -m bcjax.bench fk`" in md.splitlines()[2]  # the header names the command


def test_bad_bench_arguments_exit_1(capsys):
    """bench --batch 0 and an unknown target are errors with one line, exit 1, before any work."""
    for argv in (["fk", "--batch", "0"], ["nope"], ["fk", "--torch-threads", "0"]):
        with pytest.raises(SystemExit) as e:
            cli.parse(Config, argv, prog="python -m bcjax.bench")
        assert e.value.code == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "error" in err[0]


@pytest.fixture(scope="module")
def tiny_all(tmp_path_factory):
    """Every target once at tiny sizes, in one process (compiles shared), as `bench all --with-scaling` runs them."""
    d = tmp_path_factory.mktemp("bench")
    cfg = Config(
        what="all",
        with_scaling=True,
        batch=64,
        repeats=1,
        mjx_batch=16,
        pk_fk_batch=16,
        mj_cpu_n=16,
        pk_ik_n=8,
        pk_retries=(1,),
        pk_iters=10,
        torch_threads=(1,),
        pk_budget_s=0.5,
        data=str(d / "none.npz"),
        checkpoint=str(d / "none"),
        epochs=20,
        torch_epochs=20,
        n_samples=64,
        train_chunk=10,
        train_budget_s=0,
        policy_calls=20,
        horizon=4,
        mj_step_traj=4,
        controllers=("impedance",),
        fused=False,  # the fused rollouts' compile (~80 s here) is for a real run; test_fuse covers the step
        scaling_cap=1000,
        scaling_rollout_cap=1000,
        scaling_budget_s=60.0,
        markdown=str(d / "b.md"),
    )
    return bench.run(cfg), d


def test_every_target_reports_its_figures(tiny_all):
    """Each target returns its headline keys with positive rates, and the markdown file is written."""
    res, d = tiny_all
    keys = {
        "fk": ["fk_per_s", "fk_call_us_at_batch_8", "fk_mjx_per_s", "pk_fk_per_s", "mujoco_cpu_fk_per_s"],
        "ik": ["ik_per_s", "ws_ik_per_s", "pk_ik_per_s", "success_rate"],
        "train": ["bcjax_s", "torch_s", "bcjax_final_loss", "torch_final_loss"],
        "policy": ["latency_us_median", "throughput_per_s", "torch_latency_us_median", "numpy_latency_us_median"],
        "rollout": [
            "impedance_steps_per_s",
            "impedance_grad_steps_per_s",
            "impedance_mujoco_cpu_steps_per_s",
            "impedance_mujoco_rollout_steps_per_s",
        ],
    }
    for target, ks in keys.items():
        for k in ks:
            assert res[target][k] is not None and res[target][k] > 0, (target, k)
    assert res["scaling"]["rows"][0]["batch"] == 1000 and res["scaling"]["rows"][0]["fk_per_s"] > 0
    assert res["ik"]["ik_path"].startswith("XLA")  # the fused kernel serves GPUs only
    json.dumps(res)  # JSON-safe
    assert (d / f"scaling_{report.device_name()}.png").is_file()
    assert (d / "b.md").read_text().count("\n## ") == 6


def test_scaling_rows_give_their_fraction_of_the_bound(tiny_all, monkeypatch):
    """Each scaling row names how far fk and ik are from the memory bound and training from the FP32 peak:
    None on a device the tables do not know (this CPU), and items/s x bytes (FLOP) / the device's figure
    where they do."""
    from bcjax.bench import scaling

    row = tiny_all[0]["scaling"]["rows"][0]
    known = jax.devices()[0].device_kind in report.BANDWIDTH
    for k in (
        "fk_fraction_of_memory_bound",
        "ik_fraction_of_memory_bound",
        "train_fraction_of_fp32_peak",
        "rollout_fraction_of_fp32_peak",
    ):
        assert k in row and (row[k] is None) != known, (k, row[k])
    kind = jax.devices()[0].device_kind
    monkeypatch.setitem(report.BANDWIDTH, kind, 2e9)
    monkeypatch.setitem(report.PEAK_FP32, kind, 1e12)
    assert report.fraction_of_bandwidth(1e6, scaling.SOLVE_BYTES) == pytest.approx(0.02)
    assert scaling.TRAIN_FLOP_PER_SAMPLE == 52992  # 6 x 8,832 multiply-adds of the 3-64-64-64-7 network
    assert report.fraction_of_fp32_peak(1e6, scaling.TRAIN_FLOP_PER_SAMPLE) == pytest.approx(0.052992)


def test_step_flop_counts_the_fused_arithmetic(robot):
    """bench.rollout.step_flop, the rollouts' work a step: about 8k FLOP for the impedance period; the
    inertial feedforward adds exactly M qdd (49 products, 42 sums) and its sum with the law (7)."""
    from bcjax.bench.rollout import step_flop

    with_ff, without = step_flop(robot), step_flop(robot, inertia_ff=False)
    assert 5_000 < without < 12_000, without
    assert with_ff - without == 49 + 42 + 7


def test_peers_agree_with_bcjax(tiny_all):
    """The peers compute what bcjax computes: FK to 1e-6 m, the torch policy to 1e-5 rad, CPU MuJoCo's own
    actuators running the impedance law to 1e-5 rad (float32 vs float64; 1e-6 measured over 200 steps)."""
    res, _ = tiny_all
    assert res["fk"]["max_abs_diff_vs_fk_mjx_m"] < 1e-6
    assert res["fk"]["max_abs_diff_vs_pk_m"] < 1e-6
    assert res["fk"]["max_abs_diff_vs_mujoco_cpu_m"] < 1e-6
    assert res["policy"]["max_abs_diff_vs_torch_rad"] < 1e-5
    assert res["rollout"]["impedance_max_abs_diff_vs_mujoco_sigma0_rad"] < 1e-5
    assert res["rollout"]["impedance_grad_finite"] is True
    assert res["ik"]["success_rate"] == 1.0 and res["ik"]["err_field_max_diff_m"] < 1e-6


def test_time_to_accuracy_stops_at_the_paper_loops_final_median(tiny_all):
    """bcjax stops at its first validation at or under the PyTorch loop's final held-out median; the ratio is theirs."""
    t = tiny_all[0]["train"]
    assert t["tta_target_median_mm"] > 0 and t["tta_torch_epochs"] == 20
    assert 0 < t["tta_bcjax_median_mm"] <= t["tta_target_median_mm"]
    assert 1 <= t["tta_bcjax_epoch"] <= 20
    # The report rounds each figure to 4 significant digits (report.clean).
    assert t["tta_speedup"] == pytest.approx(t["tta_torch_s"] / t["tta_bcjax_s"], rel=1e-3)


def test_scaling_budget_excludes_an_ahead_of_time_compile():
    """A scaling figure stops growing once a size takes longer than the budget to run; a compile done ahead
    of time in the case's set-up (reported as compile_s_aot) does not count, a slow set-up otherwise does."""
    from bcjax.bench.scaling import _scaling_figure

    # a set-up well over the budget, and a run (a few ms) well under it even on a loaded machine
    cfg = Config(what="scaling", repeats=1, scaling_budget_s=1.0)

    def case(aot):
        def make(n):
            time.sleep(1.5)  # the set-up: a compile
            return (lambda a: a + 1), (jax.numpy.ones(n),), n, ({"compile_s_aot": 1.5} if aot else {})

        return make

    ran = _scaling_figure("x", case(True), [10, 100, 1000], cfg)
    assert all(r["x_per_s"] > 0 for r in ran) and all("x_skipped" not in r for r in ran)
    slow = _scaling_figure("x", case(False), [10, 100, 1000], cfg)
    assert slow[0]["x_per_s"] > 0 and slow[1]["x_per_s"] is None and "took" in slow[1]["x_skipped"]

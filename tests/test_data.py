"""The expert dataset (bcjax.data) and atomic writes (bcjax._util.atomic).

Every IK call here has the shape (400, 3) of the shared ``ik_dataset`` fixture (one
compile, several seconds on CPU); the other builds and the CLI run reuse it.
"""

import dataclasses
import json
import os

import jax
import numpy as np
import pytest
from conftest import N_DATA, PANDA_MD_Q_MAX, PANDA_MD_Q_MIN, mj_site_pos

import bcjax.data
import bcjax.data.cli
from bcjax._util import atomic
from bcjax.data.builder import build
from bcjax.data.dataset import Q_KEY, X_KEY, load_dataset, save
from bcjax.robot.workspace import Workspace

#: A box reaching past the arm's reach (about 0.85 m from the shoulder): 82 of 400 targets
#: of seed 0 are dropped.
WIDE = Workspace(x=(0.2, 1.0))


@pytest.fixture(scope="module")
def wide(data_config):
    """(Dataset, summary) of a build whose workspace is partly out of reach (same IK shape)."""
    from bcjax.robot.chain import default_robot

    return build(dataclasses.replace(data_config, workspace=WIDE), default_robot(), progress=False)


def test_build_deterministic_for_seed(data_config, ik_dataset):
    """Building twice with one seed gives identical arrays; another seed gives other targets."""
    from bcjax.robot.chain import default_robot

    ds, summary = ik_dataset
    again, summary2 = build(data_config, default_robot(), progress=False)
    np.testing.assert_array_equal(again.x, ds.x)
    np.testing.assert_array_equal(again.q, ds.q)
    assert summary2["continuity"] == summary["continuity"]
    other, _ = build(dataclasses.replace(data_config, seed=1), default_robot(), progress=False)
    assert other.x.shape == ds.x.shape  # the default workspace is reachable: nothing dropped
    assert np.abs(other.x - ds.x).max() > 0.1


@pytest.mark.parametrize("which", ["default", "wide"])
def test_labels_satisfy_fk(mj_model, ik_dataset, wide, which):
    """Every kept label puts the CPU MuJoCo hand origin within tol (1e-4 m) of its target."""
    ds, _ = ik_dataset if which == "default" else wide
    dist = np.linalg.norm(mj_site_pos(mj_model, ds.q) - ds.x, axis=-1)
    # tol on bcjax's float32 fk; the float64 reference differs by float32 rounding (~1e-6 m).
    assert dist.max() <= 1e-4 + 2e-6, dist.max()


@pytest.mark.parametrize("which", ["default", "wide"])
def test_labels_within_limits(ik_dataset, wide, which):
    """Every label lies inside the PANDA.md joint limits (float32 rounding 1e-6 rad)."""
    ds, _ = ik_dataset if which == "default" else wide
    assert ds.q.dtype == np.float32 and ds.q.shape[1] == 7
    assert np.all(ds.q >= PANDA_MD_Q_MIN - 1e-6) and np.all(ds.q <= PANDA_MD_Q_MAX + 1e-6)


def test_targets_inside_workspace(ik_dataset, wide):
    """All targets lie in the configured box."""
    assert Workspace().contains(ik_dataset[0].x).all()
    assert WIDE.contains(wide[0].x).all()


@pytest.mark.parametrize("which", ["default", "wide"])
def test_summary_consistent(data_config, ik_dataset, wide, which):
    """n_solved + n_dropped == n; the kept rows are the solved targets, in sampling order."""
    ds, s = ik_dataset if which == "default" else wide
    ws = Workspace() if which == "default" else WIDE
    assert s["n_targets"] == N_DATA
    assert s["n_solved"] + s["n_dropped"] == N_DATA
    assert s["n_solved"] == len(ds.x) == len(ds.q)
    assert s["solved_fraction"] == pytest.approx(s["n_solved"] / N_DATA, abs=1e-12)
    assert s["err_mm_max_kept"] <= 1e3 * data_config.tol
    assert 0 < s["continuity"]["pairs"] <= data_config.continuity_pairs
    assert s["continuity"]["dist_m"] == data_config.continuity_dist
    if which == "wide":
        assert 50 <= s["n_dropped"] <= 150  # 82 measured
    else:
        assert s["n_dropped"] == 0
    # Recompute the sampled targets (build's key split) and find the kept rows among them.
    k_targets, _ = jax.random.split(jax.random.PRNGKey(data_config.seed))
    x_all = np.asarray(ws.sample(k_targets, N_DATA))
    match = np.all(x_all[None, :, :] == ds.x[:, None, :], axis=-1)  # (kept, all)
    assert np.all(match.sum(1) == 1)
    idx = match.argmax(1)
    assert np.all(np.diff(idx) > 0)


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_save_load_round_trip(ik_dataset, tmp_path, suffix):
    """save writes one file in the format of its suffix; load_dataset gives back the same float32 arrays."""
    ds, _ = ik_dataset
    path = save(ds, tmp_path / f"d{suffix}")
    assert path == tmp_path / f"d{suffix}" and path.is_file()
    back = load_dataset(path)
    assert back.x.dtype == np.float32 and back.q.dtype == np.float32
    np.testing.assert_array_equal(back.x, ds.x.astype(np.float32))
    np.testing.assert_array_equal(back.q, ds.q)
    assert os.listdir(tmp_path) == [f"d{suffix}"]  # one file, no temporary files left


def test_json_follows_paper_schema(ik_dataset, tmp_path):
    """The JSON is a list of {desired_end_effector_position [3], joint_angles [7], current_state null}."""
    ds, _ = ik_dataset
    js = save(ds, tmp_path / "d.json")
    records = json.loads(js.read_text())
    assert isinstance(records, list) and len(records) == len(ds.x)
    for i in (0, len(records) - 1):
        r = records[i]
        assert set(r) == {"desired_end_effector_position", "joint_angles", "current_state"}
        assert r["current_state"] is None
        np.testing.assert_array_equal(np.float32(r["desired_end_effector_position"]), ds.x[i])
        np.testing.assert_array_equal(np.float32(r["joint_angles"]), ds.q[i])


def _records(n=3):
    return [
        {X_KEY: [0.4, 0.0, 0.5], Q_KEY: [0.0, -0.7, 0.0, -2.3, 0.0, 1.6, 0.8], "current_state": None} for _ in range(n)
    ]


def _with(field, value):
    r = _records()
    r[1][field] = value
    return r


def _without(field):
    r = _records()
    del r[1][field]
    return r


# (text of the file, regex the message must match); the bad entry is index 1.
JSON_CASES = {
    "missing_x": (json.dumps(_without(X_KEY)), rf"entry 1 has no field '{X_KEY}'"),
    "missing_q": (json.dumps(_without(Q_KEY)), rf"entry 1 has no field '{Q_KEY}'"),
    "short_x": (json.dumps(_with(X_KEY, [0.4, 0.0])), rf"entry 1 field '{X_KEY}' must be a list of 3"),
    "long_q": (json.dumps(_with(Q_KEY, [0.0] * 8)), rf"entry 1 field '{Q_KEY}' must be a list of 7"),
    "scalar_q": (json.dumps(_with(Q_KEY, 0.5)), rf"entry 1 field '{Q_KEY}' must be a list of 7"),
    "string": (json.dumps(_with(X_KEY, [0.4, "a", 0.5])), rf"entry 1 field '{X_KEY}'\[1\] is not a number"),
    "bool": (json.dumps(_with(Q_KEY, [True] + [0.0] * 6)), rf"entry 1 field '{Q_KEY}'\[0\] is not a number"),
    "null": (json.dumps(_with(Q_KEY, [0.0] * 6 + [None])), rf"entry 1 field '{Q_KEY}'\[6\] is not a number"),
    # Python's json writes (and reads) the non-standard literals NaN and Infinity.
    "nan": (json.dumps(_with(X_KEY, [0.4, float("nan"), 0.5])), rf"entry 1 field '{X_KEY}'\[1\] is not finite"),
    "inf": (
        json.dumps(_with(Q_KEY, [0.0] * 3 + [float("-inf")] + [0.0] * 3)),
        rf"entry 1 field '{Q_KEY}'\[3\] is not finite",
    ),
    "not_object": (json.dumps([_records(1)[0], [0.4, 0.0, 0.5]]), r"entry 1 is not an object"),
    "top_level_object": (json.dumps({X_KEY: [0.4, 0.0, 0.5]}), r"expected a JSON list of entries, got dict"),
    "invalid_text": ('[{"desired_end_effector_position": [0.4, 0.0', r"not valid JSON"),
    "empty": ("[]", r"dataset is empty"),
}


@pytest.mark.parametrize("case", sorted(JSON_CASES))
def test_malformed_json_raises(tmp_path, case):
    """A malformed JSON dataset raises ValueError naming the file, entry index and field."""
    text, pattern = JSON_CASES[case]
    if case == "nan":
        assert "NaN" in text  # the literal, as written by json.dumps
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=pattern) as e:
        load_dataset(path)
    assert str(path) in str(e.value)


def test_valid_json_with_extra_fields_loads(tmp_path):
    """Extra fields and integer values are accepted (the schema allows them)."""
    r = _records()
    r[0]["note"] = "extra"
    r[2][X_KEY] = [0, 0, 1]
    path = tmp_path / "ok.json"
    path.write_text(json.dumps(r))
    ds = load_dataset(path)
    np.testing.assert_array_equal(ds.x, np.float32([[0.4, 0.0, 0.5], [0.4, 0.0, 0.5], [0.0, 0.0, 1.0]]))
    assert ds.q.shape == (3, 7)


def _npz_arrays():
    rng = np.random.default_rng(0)
    return {"x": rng.uniform(0.2, 0.6, (5, 3)).astype(np.float32), "q": rng.uniform(-1, 1, (5, 7)).astype(np.float32)}


def _npz_case(name):
    a = _npz_arrays()
    if name == "missing_q":
        del a["q"]
    elif name == "x_shape":
        a["x"] = a["x"][:, :2]
    elif name == "q_1d":
        a["q"] = a["q"][0]
    elif name == "rows":
        a["q"] = a["q"][:4]
    elif name == "nan_q":
        a["q"][3, 2] = np.nan
    elif name == "inf_x":
        a["x"][2, 0] = np.inf
    elif name == "strings":
        a["x"] = np.array([["a", "b", "c"]] * 5)
    return a


NPZ_CASES = {
    "missing_q": r"missing array 'q'",
    "x_shape": r"array 'x' must have shape \(N, 3\), got \(5, 2\)",
    "q_1d": r"array 'q' must have shape \(N, 7\), got \(7,\)",
    "rows": r"x has 5 rows but q has 4",
    "nan_q": r"array 'q' entry 3 is not finite",
    "inf_x": r"array 'x' entry 2 is not finite",
    "strings": r"array 'x' is not numeric",
}


@pytest.mark.parametrize("case", sorted(NPZ_CASES))
def test_malformed_npz_raises(tmp_path, case):
    """A malformed NPZ dataset raises ValueError naming the array and the problem."""
    path = tmp_path / "bad.npz"
    np.savez(path, **_npz_case(case))
    with pytest.raises(ValueError, match=NPZ_CASES[case]):
        load_dataset(path)


def test_corrupt_npz_raises(tmp_path):
    """Random bytes in an .npz file raise ValueError, not a zip error."""
    path = tmp_path / "bad.npz"
    path.write_bytes(np.random.default_rng(0).bytes(256))
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_dataset(path)


@pytest.mark.parametrize("name", ["nope.npz", "nope.json"])
def test_missing_file_raises(tmp_path, name):
    """A missing dataset file raises FileNotFoundError naming it."""
    with pytest.raises(FileNotFoundError, match="nope"):
        load_dataset(tmp_path / name)


def test_atomic_path_failure_leaves_nothing(tmp_path):
    """An exception inside atomic_path leaves neither the target nor a temporary file."""
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError, match="writer failed"):
        with atomic.atomic_path(target) as tmp:
            tmp.write_text("half a fi")
            assert tmp.parent == tmp_path and tmp != target
            raise RuntimeError("writer failed")
    assert os.listdir(tmp_path) == []


def test_failed_write_keeps_old_file(tmp_path, monkeypatch):
    """write_text whose writer raises keeps the old contents and leaves no temporary file."""
    target = tmp_path / "out.json"
    atomic.write_text(target, "old")
    assert target.read_text() == "old"

    def broken(fd):
        raise OSError("No space left on device")  # the bytes were written, then the disk "fills up"

    monkeypatch.setattr(os, "fsync", broken)
    with pytest.raises(OSError, match="No space"):
        atomic.write_text(target, "new contents")
    monkeypatch.undo()
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.json"]


def test_write_npz_and_json_are_complete(tmp_path):
    """write_npz and write_json write readable files with nothing else beside them."""
    a = _npz_arrays()
    atomic.write_npz(tmp_path / "a.npz", **a)
    atomic.write_json(tmp_path / "m.json", {"k": 1.5})
    with np.load(tmp_path / "a.npz") as f:
        np.testing.assert_array_equal(f["x"], a["x"])
        np.testing.assert_array_equal(f["q"], a["q"])
    assert json.loads((tmp_path / "m.json").read_text()) == {"k": 1.5}
    assert sorted(os.listdir(tmp_path)) == ["a.npz", "m.json"]


@pytest.fixture
def cli_one_shape(monkeypatch):
    """Make the CLI's DataConfig use the shared IK shape (chunk and continuity pairs 400).

    Everything else of ``main`` (parsing, build, save, printing) runs as it does from the
    shell; only the chunk sizes differ, which saves two IK compiles of shapes (2000, 3)
    and (1000, 3).
    """
    parse = bcjax.data.cli.parse_args
    monkeypatch.setattr(
        bcjax.data.cli,
        "parse_args",
        lambda argv: dataclasses.replace(parse(argv), chunk=N_DATA, continuity_pairs=N_DATA),
    )


def test_cli_writes_the_dataset(tmp_path, capsys, cli_one_shape):
    """`python -m bcjax.data --n 50 --out X.npz --y -0.2,0.2` writes the NPZ (one file) and prints the summary."""
    out = tmp_path / "x.npz"
    bcjax.data.main(["--n", "50", "--out", str(out), "--y", "-0.2,0.2"])
    printed = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(printed[-1])
    assert summary["n_targets"] == 50
    assert summary["n_solved"] + summary["n_dropped"] == 50
    assert printed[0].startswith(f"solved {summary['n_solved']}/50")
    assert printed[1] == f"wrote {out}"
    a = load_dataset(out)
    assert len(a.x) == summary["n_solved"] >= 45
    assert Workspace(y=(-0.2, 0.2)).contains(a.x).all()
    assert np.abs(a.x[:, 1]).max() > 0.1  # the range was used, not a smaller default
    assert os.listdir(tmp_path) == ["x.npz"]


@pytest.mark.parametrize("argv", [["--x", "0.6,0.2"], ["--x", "0.2"], ["--y", "-0.3,a"], ["--n", "0"]])
def test_cli_bad_arguments_exit(tmp_path, capsys, argv):
    """Bad ranges or counts exit non-zero with a message before anything is built."""
    with pytest.raises(SystemExit) as e:
        bcjax.data.main(argv + ["--out", str(tmp_path / "x.npz")])
    assert e.value.code not in (0, None)
    assert "error" in capsys.readouterr().err
    assert os.listdir(tmp_path) == []


# -- the manifest of an NPZ dataset (bcjax._util.manifest) ---------------------------------------


def test_saved_npz_carries_its_manifest(tmp_path):
    """save(.npz) adds an array 'manifest': the JSON of format bcjax-dataset, the current version, bcjax's
    version, the Panda and each array's sha256 (hashlib over the float32 bytes in the file)."""
    import hashlib

    from bcjax._util import manifest as mf
    from bcjax._util.versions import __version__
    from bcjax.data.dataset import Dataset, read_manifest

    a = _npz_arrays()
    path = save(Dataset(a["x"].astype(np.float64), a["q"]), tmp_path / "d.npz")
    with np.load(path) as f:
        assert sorted(f.files) == ["manifest", "q", "x"]
        m = json.loads(f["manifest"].tobytes())
        x_file, q_file = f["x"], f["q"]
    assert m["format"] == "bcjax-dataset" and m["format_version"] == mf.FORMAT_VERSION
    assert m["bcjax_version"] == __version__ and m["robot"] == {"name": "panda"}
    assert m["arrays"]["x"] == {
        "shape": [5, 3],
        "dtype": "float32",
        "sha256": hashlib.sha256(x_file.tobytes()).hexdigest(),
    }
    assert m["arrays"]["q"]["sha256"] == hashlib.sha256(q_file.tobytes()).hexdigest()
    assert read_manifest(path) == m
    assert read_manifest(save(Dataset(a["x"], a["q"]), tmp_path / "d.json")) is None  # the paper's schema: none


def test_old_npz_loads_through_the_migration(tmp_path, caplog):
    """An NPZ of arrays x and q alone (as bcjax wrote them before the manifest) loads with the same arrays,
    reads as migrated format 0 and logs one info line naming the file."""
    import logging

    from bcjax.data.dataset import read_manifest

    a = _npz_arrays()
    path = tmp_path / "old.npz"
    atomic.write_npz(path, x=a["x"], q=a["q"])  # the old writer's call
    with caplog.at_level(logging.INFO, logger="bcjax._util.manifest"):
        ds = load_dataset(path, warn=False)
    lines = [r for r in caplog.records if r.name == "bcjax._util.manifest"]
    assert len(lines) == 1 and "old.npz" in lines[0].getMessage() and "version 0" in lines[0].getMessage()
    np.testing.assert_array_equal(ds.x, a["x"])
    np.testing.assert_array_equal(ds.q, a["q"])
    m = read_manifest(path)
    assert m["migrated_from"] == 0 and m["robot"] == {"name": "panda"}


def test_newer_npz_format_is_refused(tmp_path):
    """An NPZ whose manifest has a newer format_version is refused in one line naming the file, its version
    and this bcjax's; `data inspect` exits with that line."""
    from bcjax import BcjaxError
    from bcjax._util import manifest as mf
    from bcjax._util.versions import __version__

    a = _npz_arrays()
    m = {**mf.new(mf.DATASET), "format_version": mf.FORMAT_VERSION + 1}
    path = tmp_path / "future.npz"
    atomic.write_npz(path, x=a["x"], q=a["q"], manifest=mf.to_array(m))
    with pytest.raises(mf.NewerFormatError) as e:
        load_dataset(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and f"version {mf.FORMAT_VERSION + 1}" in msg and __version__ in msg
    assert isinstance(e.value, BcjaxError) and isinstance(e.value, ValueError)
    with pytest.raises(SystemExit) as ex:
        bcjax.data.cli.main(["inspect", str(path)])
    assert "future.npz" in str(ex.value.code) and "\n" not in str(ex.value.code)


def test_inspect_shows_the_format_line(tmp_path, capsys):
    """`data inspect FILE` prints the format line first: the current version for a new NPZ, format 0 for an old one;
    --json carries the manifest."""
    from bcjax.data.dataset import Dataset

    a = _npz_arrays()
    new = save(Dataset(a["x"], a["q"]), tmp_path / "new.npz")
    old = tmp_path / "old.npz"
    atomic.write_npz(old, x=a["x"], q=a["q"])
    bcjax.data.cli.main(["inspect", str(new)])
    assert capsys.readouterr().out.splitlines()[0].startswith("format: bcjax-dataset format 1 (bcjax ")
    bcjax.data.cli.main(["inspect", str(old)])
    assert capsys.readouterr().out.splitlines()[0].startswith("format: bcjax-dataset format 0 (no manifest")
    bcjax.data.cli.main(["inspect", str(new), "--json"])
    assert json.loads(capsys.readouterr().out)["manifest"]["format_version"] == 1

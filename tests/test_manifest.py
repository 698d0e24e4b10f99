"""bcjax._util.manifest: the versioned manifest of datasets and checkpoints, its migration and its refusals."""

import hashlib
import json
import logging

import numpy as np
import pytest

from bcjax import BcjaxError
from bcjax._util import manifest as mf
from bcjax._util.versions import __version__


def test_new_manifest_has_the_schema():
    """new() names the kind, the current format version, bcjax's version and the Panda by default."""
    m = mf.new(mf.CHECKPOINT, files={}, params_layout={"version": 1})
    assert m == {
        "format": "bcjax-checkpoint",
        "format_version": mf.FORMAT_VERSION,
        "bcjax_version": __version__,
        "robot": {"name": "panda"},
        "files": {},
        "params_layout": {"version": 1},
    }
    assert mf.new(mf.DATASET, robot={"name": "fr3"})["robot"] == {"name": "fr3"}
    with pytest.raises(mf.FormatError, match="kind"):
        mf.new("bcjax-trajectory")


def test_no_manifest_migrates_from_format_0_with_one_info_line(caplog):
    """migrate(None) is format 0 brought to 1: the Panda, unknown version and digests, one logging.info line."""
    with caplog.at_level(logging.INFO, logger="bcjax._util.manifest"):
        m = mf.migrate(None, mf.CHECKPOINT, "runs/old")
    assert m["format_version"] == 1 and m["migrated_from"] == 0 and m["format"] == mf.CHECKPOINT
    assert m["robot"] == {"name": "panda"} and m["bcjax_version"] is None
    assert m["files"] == {} and m["params_layout"] is None
    lines = [r for r in caplog.records if r.name == "bcjax._util.manifest"]
    assert len(lines) == 1 and lines[0].levelno == logging.INFO and "runs/old" in lines[0].getMessage()
    assert "version 0" in lines[0].getMessage()
    d = mf.migrate(None, mf.DATASET, "old.npz")
    assert d["arrays"] == {} and "params_layout" not in d


def test_current_manifest_passes_unchanged(caplog):
    """A manifest of the current version is returned as it is, extra fields kept, nothing logged."""
    m = {**mf.new(mf.DATASET, arrays={}), "digests_verified_by": "a later bcjax"}
    with caplog.at_level(logging.INFO, logger="bcjax._util.manifest"):
        assert mf.migrate(m, mf.DATASET, "d.npz") == m
    assert not [r for r in caplog.records if r.name == "bcjax._util.manifest"]


def test_newer_version_is_refused_in_one_line():
    """A format_version above FORMAT_VERSION raises NewerFormatError naming the file, its version and this bcjax's."""
    m = {**mf.new(mf.DATASET), "format_version": mf.FORMAT_VERSION + 1, "bcjax_version": "9.0.0"}
    with pytest.raises(mf.NewerFormatError) as e:
        mf.migrate(m, mf.DATASET, "future.npz")
    msg = str(e.value)
    assert "\n" not in msg and "future.npz" in msg and f"version {mf.FORMAT_VERSION + 1}" in msg
    assert __version__ in msg and "9.0.0" in msg and f"up to {mf.FORMAT_VERSION}" in msg
    assert isinstance(e.value, BcjaxError) and isinstance(e.value, ValueError)


@pytest.mark.parametrize(
    "bad, pattern",
    [
        ([1, 2], "must be a JSON object"),
        ({"format": "bcjax-dataset"}, "format_version must be an integer"),
        ({"format": "bcjax-dataset", "format_version": "1"}, "format_version must be an integer"),
        ({"format": "bcjax-dataset", "format_version": True}, "format_version must be an integer"),
        ({"format": "bcjax-dataset", "format_version": -1}, "format_version must be an integer"),
        ({"format": "bcjax-checkpoint", "format_version": 1}, "expected 'bcjax-dataset'"),
    ],
)
def test_malformed_manifest_is_refused(bad, pattern):
    """A manifest that is not an object, lacks an integer version or is of another kind raises FormatError."""
    with pytest.raises(mf.FormatError, match=pattern):
        mf.migrate(bad, mf.DATASET, "x.npz")


def test_array_round_trip_and_bad_array():
    """to_array / from_array keep the manifest (uint8 JSON bytes); a non-uint8 array or bad JSON is refused."""
    m = mf.new(mf.DATASET, arrays={"x": mf.array_entry(np.ones((2, 3), np.float32))})
    a = mf.to_array(m)
    assert a.dtype == np.uint8 and a.ndim == 1
    assert json.loads(a.tobytes()) == m and mf.from_array(a, mf.DATASET, "d.npz") == m
    with pytest.raises(mf.FormatError, match="uint8"):
        mf.from_array(np.zeros(3, np.float32), mf.DATASET, "d.npz")
    with pytest.raises(mf.FormatError, match="not valid JSON"):
        mf.from_array(np.frombuffer(b"{not json", np.uint8), mf.DATASET, "d.npz")


def test_array_entry_digest_is_sha256_of_bytes():
    """array_entry: shape, dtype and the sha256 of the C-order bytes (hashlib over a contiguous copy)."""
    a = np.arange(12, dtype=np.float32).reshape(4, 3)[:, ::-1]  # not contiguous
    e = mf.array_entry(a)
    assert e == {"shape": [4, 3], "dtype": "float32", "sha256": hashlib.sha256(a.copy(order="C").tobytes()).hexdigest()}


def test_write_dir_names_every_file_with_its_digest(tmp_path):
    """write_dir digests every other file of the folder (hashlib), and read_dir reads it back unchanged."""
    (tmp_path / "a.bin").write_bytes(b"abc")
    (tmp_path / "b.json").write_text("{}")
    m = mf.write_dir(tmp_path, mf.CHECKPOINT, params_layout=None)
    assert m["files"] == {
        "a.bin": {"sha256": hashlib.sha256(b"abc").hexdigest()},
        "b.json": {"sha256": hashlib.sha256(b"{}").hexdigest()},
    }
    assert json.loads((tmp_path / mf.FILE).read_text()) == m
    assert mf.read_dir(tmp_path, mf.CHECKPOINT) == m


def test_read_dir_without_manifest_lists_the_files(tmp_path):
    """A folder without manifest.json reads as migrated format 0, its files listed with unknown digests."""
    (tmp_path / "params.msgpack").write_bytes(b"x")
    m = mf.read_dir(tmp_path, mf.CHECKPOINT)
    assert m["migrated_from"] == 0 and m["files"] == {"params.msgpack": {"sha256": None}}


def test_describe_lines():
    """describe: one line naming kind, version, writer and robot; the migrated and the JSON cases say so."""
    assert mf.describe(mf.new(mf.DATASET)) == f"bcjax-dataset format 1 (bcjax {__version__}), robot panda"
    old = mf.describe(mf.migrate(None, mf.DATASET, "d.npz"))
    assert old.startswith("bcjax-dataset format 0 (no manifest") and "read as format 1" in old
    assert "JSON" in mf.describe(None)

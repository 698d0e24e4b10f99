"""One versioned manifest for what bcjax writes: datasets and checkpoints.

Every file set bcjax writes carries one JSON object that says what it is and how to read it:

    {"format": "bcjax-checkpoint",           # or "bcjax-dataset"
     "format_version": 1,                    # FORMAT_VERSION of the bcjax that wrote it
     "bcjax_version": "0.3.0",               # None where unknown (migrated from format 0)
     "robot": {"name": "panda"},             # the robot the data or policy is for
     "files": {"params.msgpack": {"sha256": "<hex>"}, ...},   # checkpoint: every other file
     "arrays": {"x": {"shape": [N, 3], "dtype": "float32", "sha256": "<hex>"}, ...},  # dataset
     "params_layout": {...}}                 # checkpoint: bcjax.model.checkpoint.params_layout

Where it lives:

* a checkpoint folder: ``manifest.json``, written after every other file into the temporary folder
  that is swapped into place in one step (bcjax._util.atomic.atomic_dir), so it names exactly the
  files beside it;
* a one-file NPZ dataset: an array ``manifest`` inside the file (the JSON's UTF-8 bytes as uint8),
  so a copy of the file keeps it;
* a JSON dataset keeps the paper's schema (a list of records) and has no manifest; a user's JSON
  never has one either.

Reading: a file set without a manifest was written before format 1 and reads as format 0;
``migrate`` brings any older manifest to FORMAT_VERSION, step by step, with one logging.info line.
A manifest newer than this bcjax knows is refused (``NewerFormatError``), naming the file, its
version and this bcjax's. The sha256 digests are written for the reader that verifies them; this
module does not refuse a mismatch.

Extending it (the robot and reliability work): a field that readers may lack goes into the current
version, read with ``.get``; a change old readers would misread bumps FORMAT_VERSION and adds a
step to ``_STEPS``, with a test that the previous version's files still load.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bcjax._util.errors import BcjaxError
from bcjax._util.versions import __version__

logger = logging.getLogger(__name__)

#: The manifest version this bcjax writes and the newest it reads.
FORMAT_VERSION = 1
DATASET = "bcjax-dataset"
CHECKPOINT = "bcjax-checkpoint"
KINDS = (DATASET, CHECKPOINT)
#: The manifest's file name in a checkpoint folder, and its array name in an NPZ dataset.
FILE = "manifest.json"
NPZ_KEY = "manifest"
#: The robot of every file written before the manifest existed (bcjax knew only the Panda).
DEFAULT_ROBOT = {"name": "panda"}


class FormatError(BcjaxError, ValueError):
    """A manifest that cannot be read, or that describes another kind of file."""


class NewerFormatError(FormatError):
    """A manifest written by a newer bcjax, in a format version this one does not know."""


def new(kind: str, *, robot: dict | None = None, **fields: Any) -> dict:
    """A manifest of the current version: format, version, bcjax's version, robot, then ``fields``.

    Args:
        kind: DATASET or CHECKPOINT.
        robot: What the file is for; DEFAULT_ROBOT if None.
        fields: The kind's own entries (``files`` and ``params_layout``; ``arrays``).
    """
    if kind not in KINDS:
        raise FormatError(f"manifest kind must be one of {KINDS}, got {kind!r}")
    return {
        "format": kind,
        "format_version": FORMAT_VERSION,
        "bcjax_version": __version__,
        "robot": dict(DEFAULT_ROBOT if robot is None else robot),
        **fields,
    }


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of bytes."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def array_entry(a: np.ndarray) -> dict:
    """An ``arrays`` entry: shape, dtype and the sha256 of the C-order bytes."""
    a = np.ascontiguousarray(a)
    return {"shape": list(a.shape), "dtype": str(a.dtype), "sha256": sha256_bytes(a.tobytes())}


def dumps(manifest: dict) -> bytes:
    """The manifest as UTF-8 JSON (indented, newline-terminated)."""
    return (json.dumps(manifest, indent=2) + "\n").encode()


def loads(data: bytes | str, kind: str, source: str | Path) -> dict:
    """Parse, check and migrate a manifest read from ``source`` (named in every error)."""
    try:
        m = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(f"{source}: the bcjax manifest is not valid JSON ({e})") from e
    return migrate(m, kind, source)


def migrate(manifest: dict | None, kind: str, source: str | Path) -> dict:
    """``manifest`` brought to FORMAT_VERSION; None (no manifest: older bcjax) is format 0.

    Raises:
        NewerFormatError: for a version newer than FORMAT_VERSION.
        FormatError: for a manifest that is not an object, has no integer version, or is of another kind.
    """
    if manifest is None:
        manifest = {"format": kind, "format_version": 0}
    if not isinstance(manifest, dict):
        raise FormatError(f"{source}: the bcjax manifest must be a JSON object, got {type(manifest).__name__}")
    v = manifest.get("format_version")
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise FormatError(f"{source}: the bcjax manifest's format_version must be an integer >= 0, got {v!r}")
    if v > FORMAT_VERSION:
        raise NewerFormatError(
            f"{source} is bcjax format version {v} (written by bcjax "
            f"{manifest.get('bcjax_version') or 'unknown'}); this bcjax ({__version__}) reads "
            f"versions up to {FORMAT_VERSION}: upgrade bcjax to read it"
        )
    if manifest.get("format") != kind:
        raise FormatError(f"{source}: its manifest says {manifest.get('format')!r}, expected {kind!r}")
    if v < FORMAT_VERSION:
        logger.info(
            "%s: bcjax format version %d%s, read through the migration to version %d",
            source,
            v,
            " (no manifest: written by an older bcjax)" if v == 0 else "",
            FORMAT_VERSION,
        )
    m = dict(manifest)
    while m["format_version"] < FORMAT_VERSION:
        m = _STEPS[m["format_version"]](m)
    if v < FORMAT_VERSION:
        m["migrated_from"] = v  # in memory only: what the file on disk holds
    return m


def _v0_to_v1(m: dict) -> dict:
    """Format 0 (no manifest) -> 1: the robot was the Panda; the version and digests are unknown."""
    out = {
        **m,
        "format_version": 1,
        "bcjax_version": m.get("bcjax_version"),
        "robot": m.get("robot") or dict(DEFAULT_ROBOT),
    }
    if m["format"] == CHECKPOINT:
        out.setdefault("files", {})
        out.setdefault("params_layout", None)
    else:
        out.setdefault("arrays", {})
    return out


#: format_version -> the step to the next version.
_STEPS: dict[int, Callable[[dict], dict]] = {0: _v0_to_v1}


# -- where manifests live ------------------------------------------------------------------------


def write_dir(folder: str | Path, kind: str, *, robot: dict | None = None, **fields: Any) -> dict:
    """Write ``folder/manifest.json`` naming every other file in ``folder`` with its sha256; return it.

    Call it last, inside the temporary folder of an atomic folder write.
    """
    folder = Path(folder)
    files = {p.name: {"sha256": sha256_file(p)} for p in sorted(folder.iterdir()) if p.is_file() and p.name != FILE}
    m = new(kind, robot=robot, files=files, **fields)
    (folder / FILE).write_bytes(dumps(m))
    return m


def read_dir(folder: str | Path, kind: str) -> dict:
    """The migrated manifest of a folder (format 0 where it has no manifest.json)."""
    path = Path(folder) / FILE
    if not path.is_file():
        m = migrate(None, kind, folder)
        m["files"] = {p.name: {"sha256": None} for p in sorted(Path(folder).iterdir()) if p.is_file()}
        return m
    try:
        data = path.read_bytes()
    except OSError as e:
        raise FormatError(f"{path}: cannot read the bcjax manifest ({e})") from e
    return loads(data, kind, path)


def to_array(manifest: dict) -> np.ndarray:
    """The manifest as a uint8 array (its JSON bytes), for an NPZ file."""
    return np.frombuffer(dumps(manifest), np.uint8)


def from_array(a: np.ndarray | None, kind: str, source: str | Path) -> dict:
    """The migrated manifest held in an NPZ array (format 0 where there is none)."""
    if a is None:
        return migrate(None, kind, source)
    a = np.asarray(a)
    if a.dtype != np.uint8 or a.ndim != 1:
        raise FormatError(
            f"{source}: array {NPZ_KEY!r} must hold the manifest's JSON bytes (uint8, 1-D), got {a.dtype} {a.shape}"
        )
    return loads(a.tobytes(), kind, source)


def describe(manifest: dict | None) -> str:
    """One line for a report: 'bcjax-dataset format 1 (bcjax 0.3.0), robot panda'."""
    if manifest is None:
        return "no manifest (the paper's JSON schema)"
    robot = (manifest.get("robot") or {}).get("name", "unknown")
    if manifest.get("migrated_from") == 0:
        return f"{manifest['format']} format 0 (no manifest: an older bcjax's), read as format {FORMAT_VERSION}, robot {robot}"
    v = manifest.get("migrated_from", manifest["format_version"])
    read_as = f", read as format {FORMAT_VERSION}" if v != FORMAT_VERSION else ""
    return (
        f"{manifest['format']} format {v} (bcjax {manifest.get('bcjax_version') or 'unknown'}){read_as}, robot {robot}"
    )

"""The dataset: targets x (N, 3) [m] and joint labels q (N, 7) [rad], in the paper's JSON or NPZ.

An NPZ dataset holds the arrays ``x``, ``q`` and ``manifest``: bcjax's versioned manifest
(bcjax._util.manifest: format, version, robot, each array's sha256) as JSON bytes, inside the file so
that a copy keeps it. An NPZ without one (written by an older bcjax, or by the user) reads as format 0.
A JSON dataset is the paper's list of records and has no manifest.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bcjax._util import atomic
from bcjax._util import manifest as mf
from bcjax._util.errors import InvalidArgumentError, MissingFileError
from bcjax.robot.chain import N_JOINTS, joint_limits

X_KEY = "desired_end_effector_position"
Q_KEY = "joint_angles"


class Dataset(NamedTuple):
    """Targets and expert labels.

    Attributes:
        x: Hand-origin targets, shape (N, 3) [m].
        q: Joint-angle labels, shape (N, 7) [rad].
    """

    x: np.ndarray
    q: np.ndarray


def to_records(ds: Dataset) -> list[dict]:
    """The paper's JSON schema: one object per sample."""
    return [
        {X_KEY: [float(v) for v in x], Q_KEY: [float(v) for v in q], "current_state": None} for x, q in zip(ds.x, ds.q)
    ]


#: Dataset file suffixes: NPZ (x, q arrays, fast) or JSON (the paper's schema).
SUFFIXES = (".npz", ".json")


def _is_dataset(path: Path) -> bool:
    try:
        load_dataset(path, warn=False)
        return True
    except (ValueError, OSError):
        return False


def check_out(out: str | Path) -> Path:
    """Refuse, before any work, a dataset path with an unknown suffix, or one holding something else, or unwritable."""
    out = Path(out)
    if out.suffix not in SUFFIXES:
        raise atomic.OutputError(f"dataset path {out} must end in .npz or .json")
    return atomic.check_output(out, "dataset", directory=False, ours=_is_dataset)


def save(ds: Dataset, out: str | Path, *, robot: dict | None = None) -> Path:
    """Write the dataset to ``out`` in one atomic step: NPZ (x, q, manifest) for .npz, the paper's JSON for .json.

    Args:
        ds: The dataset.
        out: A path ending in .npz or .json.
        robot: The manifest's robot entry (NPZ only); ``{"name": "panda"}`` if None.
    """
    out = Path(out)
    if out.suffix == ".npz":
        x, q = ds.x.astype(np.float32), ds.q.astype(np.float32)
        m = mf.new(mf.DATASET, robot=robot, arrays={"x": mf.array_entry(x), "q": mf.array_entry(q)})
        return atomic.write_npz(out, x=x, q=q, **{mf.NPZ_KEY: mf.to_array(m)})
    if out.suffix == ".json":
        return atomic.write_text(out, json.dumps(to_records(ds)))
    raise InvalidArgumentError(f"dataset path {out} must end in .npz or .json")


def _vector(entry, i: int, key: str, n: int, path) -> list[float]:
    if not isinstance(entry, dict):
        raise InvalidArgumentError(f"{path}: entry {i} is not an object")
    if key not in entry:
        raise InvalidArgumentError(f"{path}: entry {i} has no field {key!r}")
    v = entry[key]
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise InvalidArgumentError(f"{path}: entry {i} field {key!r} must be a list of {n} numbers, got {v!r}")
    for j, e in enumerate(v):
        if isinstance(e, bool) or not isinstance(e, (int, float)):
            raise InvalidArgumentError(f"{path}: entry {i} field {key!r}[{j}] is not a number: {e!r}")
        if not math.isfinite(e):
            raise InvalidArgumentError(f"{path}: entry {i} field {key!r}[{j}] is not finite: {e!r}")
    return [float(e) for e in v]


def dataset_hash(x: np.ndarray, q: np.ndarray) -> str:
    """sha256 of the float32 bytes of a dataset (x, q): what a checkpoint records of the data it was trained on."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(x, np.float32).tobytes())
    h.update(np.ascontiguousarray(q, np.float32).tobytes())
    return h.hexdigest()


def load_dataset(path: str | Path, warn: bool = True) -> Dataset:
    """Read a dataset from the paper's JSON schema or from NPZ (x, q, and the manifest where it has one).

    The paper's ``load_dataset`` + ``prepare_data`` in one: returns float32
    arrays x (N, 3) [m] and q (N, 7) [rad].

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: naming the entry index and field of the first malformed
            entry (missing key, wrong length, non-numeric, non-finite), or the
            array and problem for NPZ files; an NPZ of a newer bcjax format
            (bcjax._util.manifest.NewerFormatError) names its version and this bcjax's.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"dataset not found: {path}")
    if path.suffix == ".npz":
        try:
            with np.load(path) as f:
                arrays = {k: f[k] for k in f.files}
        except Exception as e:  # zip / pickle errors of a corrupt file
            raise InvalidArgumentError(f"{path}: not a readable .npz file ({e})") from e
        mf.from_array(arrays.get(mf.NPZ_KEY), mf.DATASET, path)  # refuses a newer format; format 0 is migrated
        for k, n in (("x", 3), ("q", N_JOINTS)):
            if k not in arrays:
                raise InvalidArgumentError(f"{path}: missing array {k!r} (have {sorted(arrays)})")
            a = arrays[k]
            if a.ndim != 2 or a.shape[1] != n:
                raise InvalidArgumentError(f"{path}: array {k!r} must have shape (N, {n}), got {a.shape}")
            if not np.issubdtype(a.dtype, np.number):
                raise InvalidArgumentError(f"{path}: array {k!r} is not numeric ({a.dtype})")
            bad = ~np.isfinite(a).all(axis=1)
            if bad.any():
                raise InvalidArgumentError(f"{path}: array {k!r} entry {int(np.argmax(bad))} is not finite")
        if arrays["x"].shape[0] != arrays["q"].shape[0]:
            raise InvalidArgumentError(f"{path}: x has {arrays['x'].shape[0]} rows but q has {arrays['q'].shape[0]}")
        x, q = arrays["x"], arrays["q"]
    else:
        try:
            records = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise InvalidArgumentError(f"{path}: not valid JSON ({e})") from e
        if not isinstance(records, list):
            raise InvalidArgumentError(f"{path}: expected a JSON list of entries, got {type(records).__name__}")
        x = [_vector(r, i, X_KEY, 3, path) for i, r in enumerate(records)]
        q = [_vector(r, i, Q_KEY, N_JOINTS, path) for i, r in enumerate(records)]
    if len(x) == 0:
        raise InvalidArgumentError(f"{path}: dataset is empty")
    with np.errstate(over="ignore"):
        ds = Dataset(x=np.asarray(x, np.float32).reshape(-1, 3), q=np.asarray(q, np.float32).reshape(-1, N_JOINTS))
    for name, a in (("x (" + X_KEY + ")", ds.x), ("q (" + Q_KEY + ")", ds.q)):
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise InvalidArgumentError(
                f"{path}: entry {int(np.argmax(bad))} field {name} overflows float32 "
                f"(|value| > {np.finfo(np.float32).max:.3g})"
            )
    if warn:
        for w in limit_warnings(ds):
            warnings.warn(f"{path}: {w}", DatasetWarning, stacklevel=2)
    return ds


def read_manifest(path: str | Path) -> dict | None:
    """The manifest of a dataset file, migrated to the current format; None for the paper's JSON.

    Raises:
        MissingFileError: if ``path`` does not exist.
        bcjax._util.manifest.NewerFormatError: for a file of a newer bcjax format.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"dataset not found: {path}")
    if path.suffix != ".npz":
        return None
    try:
        with np.load(path) as f:
            a = f[mf.NPZ_KEY] if mf.NPZ_KEY in f.files else None
    except Exception as e:  # zip / pickle errors of a corrupt file
        raise InvalidArgumentError(f"{path}: not a readable .npz file ({e})") from e
    return mf.from_array(a, mf.DATASET, path)


class DatasetWarning(UserWarning):
    """Something in a dataset that training copes with but the user should know."""


def limit_warnings(ds: Dataset) -> list[str]:
    """Labels outside the Panda's joint limits: count, first indices, and what bcjax does with them."""
    lo, hi = joint_limits()
    bad = np.flatnonzero(((ds.q < lo - 1e-6) | (ds.q > hi + 1e-6)).any(-1))
    if not bad.size:
        return []
    return [
        f"{bad.size} of {len(ds.q)} labels lie outside the joint limits (first indices "
        f"{', '.join(str(int(i)) for i in bad[:5])}); training keeps them and the policy's output is clipped "
        "into the limits (python -m bcjax.data inspect FILE says more)"
    ]

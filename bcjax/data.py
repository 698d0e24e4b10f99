"""The expert dataset: workspace targets labelled by batched IK.

    python -m bcjax.data [--n 10000] [--seed 0] [--out data/default.npz]
                         [--x 0.2,0.6] [--y -0.3,0.3] [--z 0.3,0.7]

writes ``data/default.npz`` (arrays ``x`` (N, 3) m and ``q`` (N, 7) rad) or,
for an ``--out`` ending in .json, the paper's schema (a list of objects with
``desired_end_effector_position``, ``joint_angles`` and ``current_state``), in
one atomic step.
Labels come from one consistent IK branch: every target is solved from the
ready pose with the null-space pull toward it and no random restarts; targets
that branch does not solve are dropped and counted.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from bcjax import atomic, cli, parallel
from bcjax.ik import ORIENTATIONS, ik_jit
from bcjax.ik import options as ik_options
from bcjax.robot import N_JOINTS, Robot, default_robot, joint_limits
from bcjax.workspace import Workspace

X_KEY = "desired_end_effector_position"
Q_KEY = "joint_angles"


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Build an expert dataset: workspace targets labelled by batched IK.

    Attributes:
        n: Number of targets to sample.
        seed: PRNG seed of the targets.
        out: Output file: .npz (arrays x, q) or .json (the paper's schema), written in one atomic step.
        workspace: The box the targets are sampled from.
        chunk: Targets solved per compiled IK call.
        tol: IK tolerance [m]: targets not solved to it are dropped.
        continuity_pairs: Target pairs of the label-continuity check.
        continuity_dist: Distance of the continuity check's pairs [m].
        orientation: Hand orientation the labels hold: 'none' (position only) or 'down' (hand z axis along
            the base's -z, as a pen or gripper over a table).
    """

    n: int = 10_000
    seed: int = 0
    out: str = "data/default.npz"
    workspace: Workspace = cli.nested(Workspace(), flags={"x": "x", "y": "y", "z": "z"})
    chunk: int = 2_000
    tol: float = 1e-4
    continuity_pairs: int = 1_000
    continuity_dist: float = 0.01
    orientation: Literal["none", "down"] = "none"

    def __post_init__(self):
        for name in ("n", "chunk", "continuity_pairs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("tol", "continuity_dist"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")


class Dataset(NamedTuple):
    """Targets and expert labels.

    Attributes:
        x: Hand-origin targets, shape (N, 3) [m].
        q: Joint-angle labels, shape (N, 7) [rad].
    """

    x: np.ndarray
    q: np.ndarray


def label(robot: Robot, x: jax.Array, tol: float = 1e-4, tool_axis=None):
    """Consistent-branch IK labels (no restarts) for targets (n, 3) -> IKResult; ``tool_axis`` holds the hand's z axis."""
    return ik_jit(robot, x, restarts=0, tol=tol, tool_axis=tool_axis)


def continuity(robot: Robot, key: jax.Array, ws: Workspace, n_pairs: int, dist: float, tol: float,
               tool_axis=None) -> dict:
    """Largest joint change [rad] between labels of targets ``dist`` m apart."""
    k1, k2 = jax.random.split(key)
    a = ws.sample(k1, n_pairs)
    d = jax.random.normal(k2, (n_pairs, 3))
    b = a + dist * d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    ra, rb = label(robot, a, tol, tool_axis), label(robot, b, tol, tool_axis)
    ok = np.asarray(ra.converged & rb.converged)
    dq = np.abs(np.asarray(ra.q) - np.asarray(rb.q)).max(axis=-1)[ok]
    return {
        "pairs": int(ok.sum()),
        "dist_m": dist,
        "max_joint_change_rad": float(dq.max()),
        "p99_joint_change_rad": float(np.quantile(dq, 0.99)),
    }


def build(cfg: DataConfig, robot: Robot | None = None, progress: bool = True, mesh=None) -> tuple[Dataset, dict]:
    """Sample, solve and filter; returns the dataset and a summary dict.

    Each chunk of targets is sharded over the devices of ``mesh`` (all local
    devices by default; see bcjax.parallel); the result does not depend on
    the number of devices.
    """
    robot = robot or default_robot()
    mesh = mesh or parallel.batch_mesh()
    chunk = -(-cfg.chunk // mesh.size) * mesh.size
    key = jax.random.PRNGKey(cfg.seed)
    k_targets, k_cont = jax.random.split(key)
    x = cfg.workspace.sample(k_targets, cfg.n)
    t0 = time.perf_counter()
    qs, errs = [], []
    chunks = range(0, cfg.n, chunk)
    axis = ORIENTATIONS[cfg.orientation]
    tilts = []
    for s in tqdm(chunks, desc="ik", unit="chunk", disable=not progress, file=sys.stderr):
        xs = x[s : s + chunk]
        pad = chunk - xs.shape[0]  # keep one compiled shape
        res = label(robot, parallel.shard_batch(jnp.pad(xs, ((0, pad), (0, 0)), mode="edge"), mesh), cfg.tol, axis)
        qs.append(np.asarray(res.q)[: xs.shape[0]])
        errs.append(np.asarray(res.err)[: xs.shape[0]])
        if res.tilt is not None:
            tilts.append(np.asarray(res.tilt)[: xs.shape[0]])
    q, err = np.concatenate(qs), np.concatenate(errs)
    solve_s = time.perf_counter() - t0
    ok = err <= cfg.tol
    tilt = np.concatenate(tilts) if tilts else None
    if tilt is not None:
        ok &= tilt <= ik_options(tool_axis=axis).tol_tilt
    if not ok.any():
        return Dataset(np.zeros((0, 3), np.float32), np.zeros((0, 7), np.float32)), {"n_targets": cfg.n, "n_solved": 0}
    ds = Dataset(x=np.asarray(x)[ok], q=q[ok].astype(np.float32))
    summary = {
        "n_targets": cfg.n,
        "n_solved": int(ok.sum()),
        "n_dropped": int((~ok).sum()),
        "solved_fraction": float(ok.mean()),
        "err_mm_p50": float(np.median(err) * 1e3),
        "err_mm_p99": float(np.quantile(err, 0.99) * 1e3),
        "err_mm_max_kept": float(err[ok].max() * 1e3) if ok.any() else math.nan,
        "solve_s": solve_s,
        "continuity": continuity(robot, k_cont, cfg.workspace, cfg.continuity_pairs, cfg.continuity_dist, cfg.tol,
                                 axis),
        "orientation": cfg.orientation,
    }
    if tilt is not None:
        summary["tilt_max_deg_kept"] = float(np.degrees(tilt[ok].max()))
    return ds, summary


def to_records(ds: Dataset) -> list[dict]:
    """The paper's JSON schema: one object per sample."""
    return [
        {X_KEY: [float(v) for v in x], Q_KEY: [float(v) for v in q], "current_state": None}
        for x, q in zip(ds.x, ds.q)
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


def save(ds: Dataset, out: str | Path) -> Path:
    """Write the dataset to ``out`` in one atomic step: NPZ (x, q) for .npz, the paper's JSON for .json."""
    out = Path(out)
    if out.suffix == ".npz":
        return atomic.write_npz(out, x=ds.x.astype(np.float32), q=ds.q.astype(np.float32))
    if out.suffix == ".json":
        return atomic.write_text(out, json.dumps(to_records(ds)))
    raise ValueError(f"dataset path {out} must end in .npz or .json")


def _vector(entry, i: int, key: str, n: int, path) -> list[float]:
    if not isinstance(entry, dict):
        raise ValueError(f"{path}: entry {i} is not an object")
    if key not in entry:
        raise ValueError(f"{path}: entry {i} has no field {key!r}")
    v = entry[key]
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ValueError(f"{path}: entry {i} field {key!r} must be a list of {n} numbers, got {v!r}")
    for j, e in enumerate(v):
        if isinstance(e, bool) or not isinstance(e, (int, float)):
            raise ValueError(f"{path}: entry {i} field {key!r}[{j}] is not a number: {e!r}")
        if not math.isfinite(e):
            raise ValueError(f"{path}: entry {i} field {key!r}[{j}] is not finite: {e!r}")
    return [float(e) for e in v]


def load_dataset(path: str | Path, warn: bool = True) -> Dataset:
    """Read a dataset from the paper's JSON schema or from NPZ (x, q).

    The paper's ``load_dataset`` + ``prepare_data`` in one: returns float32
    arrays x (N, 3) [m] and q (N, 7) [rad].

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: naming the entry index and field of the first malformed
            entry (missing key, wrong length, non-numeric, non-finite), or the
            array and problem for NPZ files.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset not found: {path}")
    if path.suffix == ".npz":
        try:
            with np.load(path) as f:
                arrays = {k: f[k] for k in f.files}
        except Exception as e:  # zip / pickle errors of a corrupt file
            raise ValueError(f"{path}: not a readable .npz file ({e})") from e
        for k, n in (("x", 3), ("q", N_JOINTS)):
            if k not in arrays:
                raise ValueError(f"{path}: missing array {k!r} (have {sorted(arrays)})")
            a = arrays[k]
            if a.ndim != 2 or a.shape[1] != n:
                raise ValueError(f"{path}: array {k!r} must have shape (N, {n}), got {a.shape}")
            if not np.issubdtype(a.dtype, np.number):
                raise ValueError(f"{path}: array {k!r} is not numeric ({a.dtype})")
            bad = ~np.isfinite(a).all(axis=1)
            if bad.any():
                raise ValueError(f"{path}: array {k!r} entry {int(np.argmax(bad))} is not finite")
        if arrays["x"].shape[0] != arrays["q"].shape[0]:
            raise ValueError(f"{path}: x has {arrays['x'].shape[0]} rows but q has {arrays['q'].shape[0]}")
        x, q = arrays["x"], arrays["q"]
    else:
        try:
            records = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e
        if not isinstance(records, list):
            raise ValueError(f"{path}: expected a JSON list of entries, got {type(records).__name__}")
        x = [_vector(r, i, X_KEY, 3, path) for i, r in enumerate(records)]
        q = [_vector(r, i, Q_KEY, N_JOINTS, path) for i, r in enumerate(records)]
    if len(x) == 0:
        raise ValueError(f"{path}: dataset is empty")
    with np.errstate(over="ignore"):
        ds = Dataset(x=np.asarray(x, np.float32).reshape(-1, 3), q=np.asarray(q, np.float32).reshape(-1, N_JOINTS))
    for name, a in (("x (" + X_KEY + ")", ds.x), ("q (" + Q_KEY + ")", ds.q)):
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise ValueError(f"{path}: entry {int(np.argmax(bad))} field {name} overflows float32 "
                             f"(|value| > {np.finfo(np.float32).max:.3g})")
    if warn:
        for w in limit_warnings(ds):
            warnings.warn(f"{path}: {w}", DatasetWarning, stacklevel=2)
    return ds


class DatasetWarning(UserWarning):
    """Something in a dataset that training copes with but the user should know."""


def limit_warnings(ds: Dataset) -> list[str]:
    """Labels outside the Panda's joint limits: count, first indices, and what bcjax does with them."""
    lo, hi = joint_limits()
    bad = np.flatnonzero(((ds.q < lo - 1e-6) | (ds.q > hi + 1e-6)).any(-1))
    if not bad.size:
        return []
    return [f"{bad.size} of {len(ds.q)} labels lie outside the joint limits (first indices "
            f"{', '.join(str(int(i)) for i in bad[:5])}); training keeps them and the policy's output is clipped "
            "into the limits (python -m bcjax.data inspect FILE says more)"]


def parse_args(argv=None) -> DataConfig:
    """DataConfig from command-line arguments (one flag per field; --x/--y/--z for the box)."""
    return cli.parse(DataConfig, argv, prog="python -m bcjax.data")


@dataclasses.dataclass(frozen=True)
class InspectConfig:
    """Inspect a dataset: extent, degenerate axes, labels outside the limits, fk agreement, redundancy
    switches, duplicates and contradictions.

    Attributes:
        file: The dataset file (.json in the paper's schema, or .npz).
        jump_rad: Nearest neighbours whose joints differ by more than this [rad] count as a redundancy switch.
        json: Print the report as one JSON object instead of text.
    """

    file: str = dataclasses.field(default="", metadata={"positional_str": True})
    jump_rad: float = 0.5
    json: bool = False


def inspect_main(argv) -> None:
    """``python -m bcjax.data inspect FILE``: the report of bcjax.audit; exit 1 with one line on a malformed file."""
    from bcjax import audit

    p = cli.build_parser(InspectConfig, "python -m bcjax.data inspect")
    cfg = cli.config_from(p, p.parse_args(argv))
    try:
        ds = load_dataset(cfg.file, warn=False)
        report = audit.inspect_dataset(ds, default_robot(), jump_rad=cfg.jump_rad)
    except (ValueError, FileNotFoundError) as e:
        sys.exit(f"error: {e}")
    print(json.dumps(report, default=float) if cfg.json else audit.format_report(report))


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["inspect"]:
        return inspect_main(argv[1:])
    cfg = parse_args(argv)
    try:
        check_out(cfg.out)
    except ValueError as e:
        sys.exit(f"error: {e}")
    t0 = time.perf_counter()
    ds, summary = build(cfg)
    if len(ds.x) == 0:
        sys.exit(f"error: none of the {cfg.n} targets in the box {cfg.workspace.box} m was solved: "
                 "the box lies outside the Panda's reach")
    path = save(ds, cfg.out)
    summary["total_s"] = time.perf_counter() - t0
    c = summary["continuity"]
    print(
        f"solved {summary['n_solved']}/{cfg.n} ({100 * summary['solved_fraction']:.2f}%), "
        f"dropped {summary['n_dropped']}; err p50 {summary['err_mm_p50']:.5f} mm, "
        f"p99 {summary['err_mm_p99']:.5f} mm; continuity: max joint change "
        f"{c['max_joint_change_rad']:.4f} rad between targets {100 * c['dist_m']:.0f} cm apart "
        f"({c['pairs']} pairs); {summary['total_s']:.1f} s"
    )
    print(f"wrote {path}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

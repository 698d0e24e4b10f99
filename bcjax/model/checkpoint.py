"""Checkpoints: one directory per run, written atomically.

    runs/NAME/
      params.msgpack   network, normalisation and limits (flax serialization)
      opt_state.msgpack  Adam state and epoch, for --resume
      config.json      the TrainConfig of the run
      meta.json        dataset hash, epochs done, final metrics, versions
      manifest.json    bcjax's versioned manifest (bcjax._util.manifest): format version, robot,
                       each other file's sha256, the parameters' layout; written last

params.msgpack holds one nested dict, the same since the first checkpoints (params layout 1):
``{"net": {"fc0": {"kernel", "bias"}, ..., "out": {...}[, "log_std": {...}]},
"norm": {"x_mean", "x_std", "q_mean", "q_std"}, "limits": {"q_min", "q_max"}}``, float32. In memory
the norm and limits parts become ``bcjax.model.Fixed`` (static, not leaves); a folder without
manifest.json (an older bcjax's) reads as format 0 and is migrated.

We use flax.serialization (msgpack) rather than orbax-checkpoint: the state is
a few tens of kB, one process writes it, and a plain file pair written into a
temporary directory that is renamed into place is atomic and easy to verify;
orbax's async, multi-host machinery buys nothing at this size.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from bcjax._util import atomic, cli
from bcjax._util import manifest as mf
from bcjax._util.errors import BcjaxError, InvalidArgumentError
from bcjax.data.dataset import dataset_hash  # noqa: F401  (re-exported: its old home)
from bcjax.model.network import FIXED_PARTS, architecture, freeze, policy, thaw
from bcjax.robot.chain import N_JOINTS, check_finite, check_last_dim

PARAMS = "params.msgpack"
OPT = "opt_state.msgpack"
CONFIG = "config.json"
META = "meta.json"
MANIFEST = mf.FILE
#: The layout of params.msgpack that this bcjax writes and reads (``params_layout``).
PARAMS_LAYOUT_VERSION = 1


class CheckpointError(BcjaxError, ValueError):
    """A checkpoint is missing, corrupt or does not match the run."""


class NewerCheckpointError(CheckpointError, mf.NewerFormatError):
    """A checkpoint written by a newer bcjax, in a format version this one does not know."""


def params_layout(params) -> dict:
    """The manifest's description of params.msgpack: the network's dims and which parts are fixed."""
    hidden, has_std = architecture(params)
    return {
        "version": PARAMS_LAYOUT_VERSION,
        "file": PARAMS,
        "inputs": 3,
        "outputs": N_JOINTS,
        "hidden": list(hidden),
        "log_std_head": has_std,
        "trained": ["net"],
        "fixed": {k: list(v) for k, v in FIXED_PARTS.items()},
    }


def save(path, params, opt_state, config: dict, meta: dict, *, robot: dict | None = None) -> Path:
    """Write a checkpoint directory atomically (old contents replaced only on success).

    Args:
        path: The checkpoint directory.
        params: Policy parameters (``Fixed`` parts or their ``thaw``'d arrays: the file is the same).
        opt_state: The optimizer state of ``params["net"]`` ({} for none).
        config: The run's configuration (config.json).
        meta: Dataset hash, epochs, metrics (meta.json).
        robot: The manifest's robot entry; ``{"name": "panda"}`` if None.
    """
    path = Path(path)
    arrays = jax.device_get(thaw(params))
    with atomic.atomic_dir(path) as tmp:
        (tmp / PARAMS).write_bytes(serialization.to_bytes(arrays))
        (tmp / OPT).write_bytes(serialization.msgpack_serialize(serialization.to_state_dict(jax.device_get(opt_state))))
        (tmp / CONFIG).write_text(json.dumps(config, indent=2) + "\n")
        (tmp / META).write_text(json.dumps(meta, indent=2) + "\n")
        mf.write_dir(tmp, mf.CHECKPOINT, robot=robot, params_layout=params_layout(arrays))  # last: names the rest
    return path


def is_checkpoint(path) -> bool:
    """Whether ``path`` is a directory holding a bcjax checkpoint (its parameter, config and meta files)."""
    path = Path(path)
    return path.is_dir() and all((path / n).is_file() for n in (PARAMS, CONFIG, META))


def check_out(path) -> Path:
    """Refuse, before any work, a checkpoint path that is a file, a directory of something else, or unwritable."""
    atomic.recover_dir(path)
    return atomic.check_output(path, "checkpoint", directory=True, ours=is_checkpoint)


def _require(path: Path) -> None:
    atomic.recover_dir(path)
    if not path.is_dir():
        raise CheckpointError(f"checkpoint directory not found: {path} (train one with `{cli.train_hint()}`)")
    for name in (PARAMS, CONFIG, META):
        if not (path / name).is_file():
            raise CheckpointError(f"{path} is not a complete checkpoint: {name} is missing")


def read_json(path: Path, name: str) -> dict:
    try:
        return json.loads((path / name).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path / name} is corrupt: {e}") from e


def read_manifest(path) -> dict:
    """The checkpoint's manifest, migrated to the current format (format 0: a folder without one).

    Raises:
        NewerCheckpointError: for a checkpoint of a newer bcjax format, naming both versions.
        CheckpointError: for an unreadable or foreign manifest.json.
    """
    path = Path(path)
    try:
        m = mf.read_dir(path, mf.CHECKPOINT)
    except mf.NewerFormatError as e:
        raise NewerCheckpointError(str(e)) from e
    except mf.FormatError as e:
        raise CheckpointError(str(e)) from e
    layout = m.get("params_layout")
    if isinstance(layout, dict) and layout.get("version") != PARAMS_LAYOUT_VERSION:
        raise CheckpointError(
            f"{path / MANIFEST}: params layout version {layout.get('version')!r} is not the "
            f"{PARAMS_LAYOUT_VERSION} this bcjax reads"
        )
    return m


def load_params(path) -> tuple[dict, dict, dict]:
    """Return (params, config, meta) of a checkpoint directory; the params' norm and limits are ``Fixed``."""
    params, config, meta, _ = _load(path)
    return params, config, meta


def _load(path) -> tuple[dict, dict, dict, dict]:
    """(params, config, meta, manifest) of a checkpoint directory, checked."""
    path = Path(path)
    _require(path)
    manifest = read_manifest(path)
    try:
        params = serialization.msgpack_restore((path / PARAMS).read_bytes())
    except Exception as e:  # msgpack raises several unrelated types
        raise CheckpointError(f"{path / PARAMS} is corrupt: {e}") from e
    if not isinstance(params, dict) or not {"net", "norm", "limits"} <= set(params):
        raise CheckpointError(f"{path / PARAMS} does not hold bcjax policy parameters")
    try:
        params = jax.tree_util.tree_map(jnp.asarray, params)
        hidden, has_std = architecture(params)
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        raise CheckpointError(f"{path / PARAMS} has an unexpected layout: {e}") from e
    config, meta = read_json(path, CONFIG), read_json(path, META)
    _check_params(path, params, hidden, has_std, config)
    if manifest.get("params_layout") is None:  # format 0: the layout is the file's own
        manifest["params_layout"] = params_layout(params)
    return freeze(params), config, meta, manifest


def _check_params(path: Path, params: dict, hidden: tuple[int, ...], has_std: bool, config: dict) -> None:
    """Shapes consistent with each other and with config.json, every value finite."""
    want = tuple(config.get("hidden", hidden)) if isinstance(config, dict) else hidden
    if tuple(want) != hidden:
        raise CheckpointError(f"{path}: config.json says hidden {list(want)} but the parameters have {list(hidden)}")
    net, fan_in = params["net"], 3
    for name, width in (
        [(f"fc{i}", h) for i, h in enumerate(hidden)]
        + [("out", N_JOINTS)]
        + ([("log_std", N_JOINTS)] if has_std else [])
    ):
        k, b = net[name]["kernel"], net[name]["bias"]
        fi = hidden[-1] if name in ("out", "log_std") and hidden else fan_in
        if k.shape != (fi, width) or b.shape != (width,):
            raise CheckpointError(
                f"{path / PARAMS}: layer {name} has kernel {tuple(k.shape)} and bias {tuple(b.shape)}, "
                f"expected ({fi}, {width}) and ({width},)"
            )
        if name.startswith("fc"):
            fan_in = width
    shapes = {
        ("norm", "x_mean"): 3,
        ("norm", "x_std"): 3,
        ("norm", "q_mean"): N_JOINTS,
        ("norm", "q_std"): N_JOINTS,
        ("limits", "q_min"): N_JOINTS,
        ("limits", "q_max"): N_JOINTS,
    }
    for (group, key), n in shapes.items():
        a = params[group].get(key) if isinstance(params[group], dict) else None
        if a is None or a.shape != (n,):
            raise CheckpointError(
                f"{path / PARAMS}: {group}.{key} must have shape ({n},), got {None if a is None else tuple(a.shape)}"
            )
    bad = [
        jax.tree_util.keystr(k)
        for k, v in jax.tree_util.tree_leaves_with_path(params)
        if not bool(jnp.isfinite(v).all())
    ]
    if bad:
        raise CheckpointError(
            f"{path / PARAMS} holds non-finite parameters in {', '.join(bad[:3])} "
            "(a diverged run?): refusing to load it"
        )


#: The configuration fields a resumed run must share with the run it continues.
RESUME_KEEP = ("hidden", "loss", "normalize", "val_frac", "seed", "batch_size")


class OpenedRun(NamedTuple):
    """What a training run starts from (``open_run``): nothing, a checkpoint's weights, or a run to continue.

    Attributes:
        params: The parameters to start from (``init_from`` or resumed), or None for fresh ones.
        opt_state: The saved optimizer state as a state dict (resume only; flax's
            ``serialization.from_state_dict`` fits it into the optimizer's own structure), else None.
        meta: The resumed checkpoint's meta.json, else None.
        epochs_done: Epochs already trained (resume), else 0.
    """

    params: dict | None
    opt_state: dict | None
    meta: dict | None
    epochs_done: int


def open_run(out, *, config: dict, save: bool = True, resume: bool = False, init_from: str = "") -> OpenedRun:
    """Check a training run's checkpoint folder and read what it starts from, before any work.

    Args:
        out: The run's checkpoint directory: new, empty or a bcjax checkpoint, and writable (if ``save``).
        config: The run's configuration (``dataclasses.asdict`` of its TrainConfig): its ``hidden`` and
            ``loss`` must match an ``init_from`` checkpoint's network, its RESUME_KEEP fields the resumed run's.
        save: Whether the run will write ``out``.
        resume: Continue the run saved in ``out``.
        init_from: Start from this checkpoint's weights (a fine-tune), with a fresh optimizer.

    Raises:
        InvalidArgumentError: for both ``resume`` and ``init_from``.
        CheckpointError: a missing or damaged checkpoint, another network, another configuration, or a
            resumed run that already has its epochs; OutputError: an ``out`` that cannot be written.
    """
    if init_from and resume:
        raise InvalidArgumentError("use either --resume or --init-from, not both")
    if save:
        check_out(out)
    want = (tuple(config["hidden"]), config["loss"] == "nll")
    if init_from:
        params, _, _ = load_params(init_from)
        if architecture(params) != want:
            raise CheckpointError(f"{init_from} has architecture {architecture(params)}, the run asks for {want}")
        return OpenedRun(params, None, None, 0)
    if not resume:
        return OpenedRun(None, None, None, 0)
    params, saved, meta = load_params(out)
    diff = {
        k: (saved.get(k), v)
        for k, v in config.items()
        if k in RESUME_KEEP and saved.get(k) != (list(v) if isinstance(v, tuple) else v)
    }
    if diff:
        raise CheckpointError(f"cannot resume {out}: config differs in {diff} (saved, requested)")
    if not (Path(out) / OPT).is_file():
        raise CheckpointError(f"{out} has no {OPT}: cannot resume")
    try:
        opt_state = serialization.msgpack_restore((Path(out) / OPT).read_bytes())
    except Exception as e:  # msgpack raises several unrelated types
        raise CheckpointError(f"{Path(out) / OPT} is corrupt: {e}") from e
    done = int(meta["epochs_done"])
    if done >= config["epochs"]:
        raise CheckpointError(f"{out} already has {done} epochs; ask for more with --epochs")
    return OpenedRun(params, opt_state, meta, done)


def load_opt_state(path, template) -> Any:
    """Restore the optimizer state saved beside the parameters into ``template``."""
    path = Path(path)
    if not (path / OPT).is_file():
        raise CheckpointError(f"{path} has no {OPT}: cannot resume")
    try:
        state = serialization.msgpack_restore((path / OPT).read_bytes())
        return serialization.from_state_dict(template, state)
    except Exception as e:
        raise CheckpointError(f"{path / OPT} is corrupt or from another configuration: {e}") from e


@dataclasses.dataclass(frozen=True)
class Policy:
    """A trained policy: ``pi(x)`` maps (..., 3) [m] to (..., 7) [rad], in limits.

    Two routes compute the same ``bcjax.policy(params, x)``:

    * a single numpy target, ``np.ndarray`` of shape (3,): numpy in, numpy out
      (float32, shape (7,)), evaluated by numpy on weights held on the host.
      This is the call a control loop makes; it skips the jit dispatch and the
      device transfers that dominate a 3-64-64-64-7 network at batch 1.
    * anything else (jax arrays, batches, lists, tracers under the user's
      jit/vmap/grad): the jitted JAX ``policy``, returning a jax.Array.

    The two agree to float32 rounding (tests/test_checkpoint.py: 1e-6 rad).

    ``pi.params`` is ``{"net": weights, "norm": Fixed, "limits": Fixed}``: its pytree leaves are the
    network's weights alone, so ``jax.grad(lambda p: loss(bcjax.policy(p, x)))(pi.params)`` returns
    gradients of the weights, and the normalisation and joint limits pass through as static data
    (constants of a jitted program). Parameters given with plain arrays there are frozen so.

    Attributes:
        params: Parameters for the pure ``bcjax.policy(params, x)``.
        config: The training configuration (dict).
        meta: Dataset hash, epochs and final metrics (dict).
        path: The checkpoint directory.
        refine: Damped Gauss-Newton steps on fk after the network (0: the network alone).
        manifest: The checkpoint's manifest (bcjax._util.manifest: format version, robot, files,
            params layout), or None for a policy not read from disk.
    """

    params: dict
    config: dict = dataclasses.field(repr=False)
    meta: dict = dataclasses.field(repr=False)
    path: Path
    refine: int = 0
    manifest: dict | None = dataclasses.field(default=None, repr=False, compare=False)
    _fn: Callable = dataclasses.field(repr=False, default=jax.jit(policy))
    _host: tuple = dataclasses.field(repr=False, init=False, compare=False, default=())

    def __post_init__(self):
        object.__setattr__(self, "params", freeze(self.params))
        object.__setattr__(self, "_host", _host_weights(self.params))

    def __repr__(self) -> str:
        hidden, has_std = architecture(self.params)
        path = str(self.path)
        if len(path) > 120:
            path = "..." + path[-117:]
        dims = "-".join(str(d) for d in (3, *hidden, len(self.params["limits"]["q_min"])))
        return (
            f"Policy(path={path!r}, net={dims}{', log_std_head' if has_std else ''}, "
            f"n_joints={len(self.params['limits']['q_min'])}, refine={self.refine})"
        )

    def __call__(self, x):
        if type(x) is np.ndarray and x.shape == (3,) and not self.refine:
            if x.dtype.kind not in "fiu" or not np.isfinite(x).all():
                check_finite("x", x)  # raises, naming the bad value (or passes: booleans)
            return _numpy_policy(self._host, x)
        if not isinstance(x, jax.core.Tracer):
            x = jnp.asarray(x, jnp.float32)
            check_last_dim("x", x, 3)
            check_finite("x", x)
        if self.refine:
            from bcjax.robot.chain import default_robot

            return _refined(self.params, x, default_robot(), self.refine)
        return self._fn(self.params, x)


@functools.partial(jax.jit, static_argnames="steps")
def _refined(params, x, robot, steps: int):
    """policy then ``steps`` damped Gauss-Newton steps on fk (bcjax.refine), as one compiled function."""
    from bcjax.ik_solver.solve import refine

    return refine(robot, x, policy(params, x), steps=steps)


def _host_weights(params) -> tuple:
    """(layers [(W (in, out), b (out,))...], x_mean, x_std, q_mean, q_std, q_min, q_max) as float32 numpy."""
    hidden, _ = architecture(params)
    net = params["net"]

    def f32(a):
        return np.array(a, np.float32)

    layers = tuple(
        (f32(net[n]["kernel"]), f32(net[n]["bias"])) for n in [f"fc{i}" for i in range(len(hidden))] + ["out"]
    )
    nrm, lim = params["norm"], params["limits"]
    return (
        layers,
        f32(nrm["x_mean"]),
        f32(nrm["x_std"]),
        f32(nrm["q_mean"]),
        f32(nrm["q_std"]),
        f32(lim["q_min"]),
        f32(lim["q_max"]),
    )


def _numpy_policy(host: tuple, x: np.ndarray) -> np.ndarray:
    """``bcjax.policy`` for one target (3,) [m] in float32 numpy: the same operations in the same order."""
    layers, x_mean, x_std, q_mean, q_std, q_min, q_max = host
    h = (x.astype(np.float32) - x_mean) / x_std
    for w, b in layers[:-1]:
        h = h @ w
        h += b
        np.maximum(h, 0.0, out=h)
    w, b = layers[-1]
    z = h @ w
    z += b
    q = q_std * z
    q += q_mean
    np.maximum(q, q_min, out=q)
    np.minimum(q, q_max, out=q)
    return q


def load_policy(path, refine: int | None = None) -> Policy:
    """Load a checkpoint directory written by ``python -m bcjax.train``.

    Args:
        path: The checkpoint directory.
        refine: Damped Gauss-Newton steps on fk after the network (``bcjax.refine``): IK precision at
            near-policy speed; 0 is the network alone. None: the checkpoint's own (``train --refine``,
            which trains the network for its refined output; 0 for any other checkpoint).

    Raises:
        CheckpointError: if the directory is missing, incomplete or corrupt; NewerCheckpointError
            (a CheckpointError) if a newer bcjax wrote it in a format version this one does not know.
    """
    if refine is not None and (isinstance(refine, bool) or not isinstance(refine, int) or refine < 0):
        raise InvalidArgumentError(f"refine must be a number of steps >= 0, got {refine!r}")
    params, config, meta, manifest = _load(path)
    if refine is None:
        refine = int(config.get("refine", 0))
    return Policy(params=params, config=config, meta=meta, path=Path(path), refine=refine, manifest=manifest)

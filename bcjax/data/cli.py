"""``python -m bcjax.data``: build a dataset, or ``inspect`` one.

Only the options are imported before the arguments are parsed, so ``--help`` and a usage error answer
without starting JAX.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

from bcjax._util import cli
from bcjax._util.errors import BcjaxError, InvalidArgumentError
from bcjax.data.config import DataConfig

#: The two forms of the command, as its help gives them.
USAGE = "python -m bcjax.data [build flags]\n       python -m bcjax.data inspect FILE [--jump-rad RAD] [--json]"
EPILOG = (
    "The subcommand `python -m bcjax.data inspect FILE` reports on an existing dataset instead of building "
    "one (its flags: python -m bcjax.data inspect --help)."
)


def parse_args(argv=None) -> DataConfig:
    """DataConfig from command-line arguments (one flag per field; --x/--y/--z for the box)."""
    return cli.parse(DataConfig, argv, prog="python -m bcjax.data", usage=USAGE, epilog=EPILOG)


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
    """``python -m bcjax.data inspect FILE``: the report of bcjax.data.audit; exit 1 with one line on a malformed file."""
    p = cli.build_parser(InspectConfig, "python -m bcjax.data inspect")
    cfg = cli.config_from(p, p.parse_args(argv))
    from bcjax._util.manifest import describe
    from bcjax.data import audit
    from bcjax.data.dataset import load_dataset, read_manifest
    from bcjax.robot.chain import default_robot

    try:
        ds = load_dataset(cfg.file, warn=False)
        manifest = read_manifest(cfg.file)
        report = audit.inspect_dataset(ds, default_robot(), jump_rad=cfg.jump_rad)
    except (BcjaxError, ValueError, FileNotFoundError) as e:
        sys.exit(f"error: {e}")
    if cfg.json:
        print(json.dumps({**report, "manifest": manifest}, default=float))
    else:
        print(f"format: {describe(manifest)}\n{audit.format_report(report)}")


def _build(cfg: DataConfig):
    """Check the output, build the dataset and save it: (start time, dataset, summary, path written)."""
    # JAX starts here, after the arguments are known.
    from bcjax.data.builder import build
    from bcjax.data.dataset import check_out, save

    check_out(cfg.out)
    t0 = time.perf_counter()
    ds, summary = build(cfg)
    if len(ds.x) == 0:
        raise InvalidArgumentError(
            f"none of the {cfg.n} targets in the box {cfg.workspace.box} m was solved: "
            "the box lies outside the Panda's reach"
        )
    return t0, ds, summary, save(ds, cfg.out)


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["inspect"]:
        return inspect_main(argv[1:])
    cfg = parse_args(argv)
    from bcjax._util.lock import Terminated, exit_on_signal, output_lock

    try:  # SIGTERM/SIGHUP as an exception: the atomic write's temporary and the lock file are cleaned up
        with exit_on_signal(), output_lock(cfg.out, "dataset"):
            t0, ds, summary, path = _build(cfg)
    except (BcjaxError, ValueError) as e:
        sys.exit(f"error: {e}")
    except KeyboardInterrupt as e:
        name = "SIGINT" if not isinstance(e, Terminated) else str(e)
        print(f"bcjax.data: stopped by {name} before the dataset was complete; {cfg.out} is untouched", file=sys.stderr)
        sys.exit(128 + getattr(e, "signum", 2))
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

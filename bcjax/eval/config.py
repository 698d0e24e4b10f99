"""The evaluation's configuration: which path, open or closed loop, where the results go."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Literal

import numpy as np

import bcjax  # noqa: F401  (first: sets the fast XLA CPU flags before JAX starts)
from bcjax._util import cli
from bcjax._util.errors import BcjaxError, InvalidArgumentError
from bcjax.eval import traj
from bcjax.sim.options import FEEDBACK_GAIN, FEEDBACK_LEAD  # JAX-free: --help builds its flags from this module

#: Shoulder (joint 2 axis) position in the base frame [m] and the arm's reach from it [m].
SHOULDER = np.array([0.0, 0.0, 0.333])
REACH = 0.855
#: Largest --points, and the longest --settle [s] (at the 2 ms timestep, 30,000 simulation steps).
MAX_POINTS = 100_000
MAX_SETTLE_S = 60.0
#: Default points per kind: per side for squares, in all for the others.
DEFAULT_POINTS = {"square": 100, "circle": 400, "random": 500, "freehand": None}


class UnreachableError(BcjaxError, ValueError):
    """The path leaves the space the IK ground truth can reach."""


_SPEED = traj.SPEED  # (inside EvalConfig's body the field ``traj`` shadows the module)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluate a trained policy on a reference path, open loop and closed loop.

    Angles are radians here; the command line takes degrees for ``--yaw`` and
    ``--tilt`` and converts them.

    Attributes:
        traj: Reference path kind.
        size: Square: side length [m].
        yaw: Square, circle: rotation about z [deg on the command line].
        tilt: Square, circle: tilt of the plane about its own x axis [deg on the command line].
        center: Square, circle: centre X,Y,Z [m]; freehand: Z is the height of x,y-only files.
        radius: Circle: radius [m].
        points: Square: points per side (default 100); circle, random: points in all (400, 500);
            freehand: resample to this many (default: as many as the file holds).
        file: Freehand: CSV or JSON file of points (python -m bcjax.draw writes one).
        seed: Random: path seed; closed loop: seed of the simulation noise.
        speed: Path speed [m/s]; sets the timestamps.
        checkpoint: Trained checkpoint directory.
        out: Output directory (default: <checkpoint>/eval/<name>/, the name from the path kind and the options
            that change the result: square, square-closed-sigma0.5-refine2, ...; see EvalConfig.run_name).
        overwrite: Replace an existing evaluation in the output directory; without it an existing result is refused.
        closed_loop: Also simulate the Panda tracking the predictions (MJX); --sigma, --settle, --controller and
            --feedback need it.
        sigma: Closed loop: SDE noise on joint velocities [rad/s/sqrt(s)]; 0 is deterministic.
        settle: Closed loop: hold the final command this long after the path [s].
        tol: IK ground-truth tolerance [m]; a point not solved to it is unreachable.
        baseline: Also time bcjax.ik per waypoint against the policy (metrics 'baseline').
        plots: Write the PNG plots.
        render: Write sim.gif of the Panda following the path, with the reference path and the hand's trace
            (needs OpenGL: EGL or OSMesa).
        render_size: Width,height of the GIF [pixels].
        refine: Damped Gauss-Newton steps on fk from the network's output (bcjax.refine); 0: the network alone;
            default: the checkpoint's own (0 unless it was trained with --refine).
        controller: Closed loop: the simulated joint controller: 'impedance' (gravity-compensated joint
            impedance, as a real Franka's) or 'servo' (the MJCF's uncompensated position servos).
        feedback: Closed loop: also run task-space feedback (the measured hand position corrects the policy's
            target; bcjax.sim.simulate_feedback); x_sim is then the feedback run.
        gain: Feedback: integral gain [1/s], finite and >= 0 (needs --feedback, as --lead does).
        lead: Feedback: look-ahead of the measured hand error [s] (its velocity term damps the loop), finite and
            >= 0; 0: the plain integrator.
        adapt: Fine-tune the policy for at most this many seconds on IK labels around the path before running
            it (bcjax.sim.adapt); the adapted checkpoint is saved to <out>/adapted, never over the source; 0: off.
    """

    traj: Literal["square", "circle", "random", "freehand"] = "square"
    size: float = 0.15
    yaw: float = dataclasses.field(default=0.0, metadata={"unit": "deg"})
    tilt: float = dataclasses.field(default=0.0, metadata={"unit": "deg"})
    center: tuple[float, float, float] = dataclasses.field(default=(0.4, 0.0, 0.5), metadata={"metavar": "X,Y,Z"})
    radius: float = 0.1
    points: int | None = None
    file: str | None = None
    seed: int = 0
    speed: float = _SPEED
    checkpoint: str = "runs/default"
    out: str | None = None
    overwrite: bool = False
    closed_loop: bool = False
    sigma: float = 0.0
    settle: float = 0.2
    tol: float = 1e-4
    baseline: bool = False
    plots: bool = True
    render: bool = False
    render_size: tuple[int, int] = dataclasses.field(default=(640, 480), metadata={"metavar": "W,H"})
    refine: int | None = None
    controller: Literal["impedance", "servo"] = "impedance"
    feedback: bool = False
    gain: float = FEEDBACK_GAIN
    lead: float = FEEDBACK_LEAD
    adapt: float = 0.0

    def __post_init__(self):
        if self.traj not in traj.KINDS:
            raise InvalidArgumentError(f"traj must be one of {', '.join(traj.KINDS)}, got {self.traj!r}")
        for name in ("size", "radius", "speed", "tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidArgumentError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("sigma", "settle"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidArgumentError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("yaw", "tilt"):
            if not math.isfinite(getattr(self, name)):
                raise InvalidArgumentError(f"{name} must be finite, got {getattr(self, name)!r}")
        c = tuple(self.center)
        if len(c) != 3 or not all(math.isfinite(v) for v in c):
            raise InvalidArgumentError(f"center must be three finite numbers x,y,z [m], got {self.center!r}")
        object.__setattr__(self, "center", tuple(float(v) for v in c))
        if self.points is not None and (
            int(self.points) != self.points or self.points < (2 if self.traj == "freehand" else 1)
        ):
            raise InvalidArgumentError(f"points must be a positive integer, got {self.points!r}")
        if self.points is not None and self.points > MAX_POINTS:
            raise InvalidArgumentError(f"points must be at most {MAX_POINTS}, got {self.points!r}")
        if self.refine is not None:
            from bcjax.ik_solver.solve import check_refine_steps

            check_refine_steps(self.refine)
        if len(self.render_size) != 2 or not all(16 <= int(v) <= 4096 for v in self.render_size):
            raise InvalidArgumentError(f"render_size must be W,H in 16..4096 pixels, got {self.render_size!r}")
        if not (isinstance(self.gain, (int, float)) and math.isfinite(self.gain) and self.gain >= 0):
            raise InvalidArgumentError(f"gain must be a finite number >= 0 [1/s], got {self.gain!r}")
        if not (isinstance(self.lead, (int, float)) and math.isfinite(self.lead) and self.lead >= 0):
            raise InvalidArgumentError(f"lead must be a finite number >= 0 [s], got {self.lead!r}")
        if not (isinstance(self.adapt, (int, float)) and math.isfinite(self.adapt) and 0 <= self.adapt <= 600):
            raise InvalidArgumentError(f"adapt must be a number of seconds in [0, 600], got {self.adapt!r}")
        if self.controller not in ("impedance", "servo"):
            raise InvalidArgumentError(f"controller must be 'impedance' or 'servo', got {self.controller!r}")
        if self.settle > MAX_SETTLE_S:
            raise InvalidArgumentError(f"settle must be at most {MAX_SETTLE_S:g} s, got {self.settle!r}")
        if self.traj == "freehand" and not self.file:
            raise InvalidArgumentError("--traj freehand needs --file PATH (a CSV or JSON list of points)")
        if self.traj != "freehand" and self.file:
            raise InvalidArgumentError(f"--file is for --traj freehand, not {self.traj}")
        self._check_dependent_options()

    def _check_dependent_options(self) -> None:
        """Refuse options set away from their defaults that mean nothing without the option they need
        (``--sigma`` without ``--closed-loop``, ``--gain`` without ``--feedback``): ignored, they would
        silently give another run than the one asked for."""
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for needs, names in (("closed_loop", CLOSED_LOOP_OPTIONS), ("feedback", FEEDBACK_OPTIONS)):
            if getattr(self, needs):
                continue
            bad = [n for n in names if getattr(self, n) != defaults[n]]
            if bad:
                flags = ", ".join(_flag(n) for n in bad)
                raise InvalidArgumentError(f"{flags} need{'s' if len(bad) == 1 else ''} {_flag(needs)}")

    def run_name(self) -> str:
        """The default output folder's name: the path kind, then the options that change the result away from
        their defaults: ``square``, ``square-closed``, ``random-closed-feedback-sigma0.5-refine2``,
        ``freehand-<file stem>``, ... (the path's own shape and seed are not named: an existing result of
        another shape is refused, never replaced, without --overwrite)."""
        parts = [self.traj]
        if self.traj == "freehand" and self.file:
            stem = re.sub(r"[^A-Za-z0-9_.]+", "_", Path(self.file).stem).strip("._")
            if stem:
                parts.append(stem[:40])
        if self.closed_loop:
            parts.append("closed")
            if self.controller != "impedance":
                parts.append(self.controller)
            if self.feedback:
                parts.append("feedback")
            if self.sigma:
                parts.append(f"sigma{self.sigma:g}")
        if self.refine is not None:
            parts.append(f"refine{self.refine}")
        if self.adapt:
            parts.append(f"adapt{self.adapt:g}")
        return "-".join(parts)

    def out_dir(self) -> Path:
        """Where the run writes: ``out``, or ``<checkpoint>/eval/<run_name()>/``."""
        return Path(self.out) if self.out else Path(self.checkpoint) / "eval" / self.run_name()


#: Options that only mean something in the closed-loop simulation, and those of its task-space feedback.
CLOSED_LOOP_OPTIONS = ("sigma", "settle", "controller", "feedback")
FEEDBACK_OPTIONS = ("gain", "lead")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def parse_args(argv=None) -> EvalConfig:
    """EvalConfig from command-line arguments (one flag per field; degrees for --yaw and --tilt)."""
    return cli.parse(EvalConfig, argv, prog="python -m bcjax.eval")

"""The simulation's options, importable without JAX: the controllers' names, the feedback's defaults and
the SDE term's options.

The command lines build their flags from these before any simulation code (and JAX) is imported.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from bcjax._util.errors import InvalidArgumentError

#: The controllers of ``bcjax.sim.rollout``; the first is the default.
CONTROLLERS = ("impedance", "servo")
#: Default integral gain of bcjax.sim.simulate_feedback [1/s].
FEEDBACK_GAIN = 100.0
#: Default look-ahead of the measured hand error [s]: its velocity term damps the loop (tests/test_sim.py: a
#: step from c = 0 without overshoot along the error; on squares under noise it tracks closer than the plain
#: integrator: experiments/feedback_squares.md).
FEEDBACK_LEAD = 0.03


def check_controller(controller: str) -> str:
    """Return ``controller`` if it names one of CONTROLLERS, else raise ValueError."""
    if controller not in CONTROLLERS:
        raise InvalidArgumentError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    return controller


@dataclasses.dataclass(frozen=True)
class SDEConfig:
    """Options of the rollout and its loss.

    Attributes:
        sigma: Diffusion scale on joint velocities [rad/s/sqrt(s)].
        horizon: Rollout steps T (each one model timestep, 2 ms by default).
        samples: Noise samples K per target.
        tail: Fraction of the horizon, at its end, averaged by the loss, in (0, 1].
        start: Where rollouts start at rest: 'command' (at q_cmd) or 'ready' (the ready pose).
        controller: The simulated joint controller of bcjax.sim.rollout: 'impedance' (the real
            Franka's gravity-compensated joint impedance) or 'servo' (uncompensated position servos).
    """

    sigma: float = 0.5
    horizon: int = 50
    samples: int = 4
    tail: float = 0.5
    start: Literal["command", "ready"] = "command"
    controller: Literal["impedance", "servo"] = "impedance"

    def __post_init__(self):
        # sigma may be traced (a jitted function building the config from an argument): checked where concrete.
        if isinstance(self.sigma, (int, float)) and not (math.isfinite(self.sigma) and self.sigma >= 0):
            raise InvalidArgumentError(f"sigma must be a finite number >= 0 [rad/s/sqrt(s)], got {self.sigma!r}")
        for name in ("horizon", "samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InvalidArgumentError(f"{name} must be a positive integer, got {v!r}")
        if not 0.0 < self.tail <= 1.0:
            raise InvalidArgumentError(f"tail must be in (0, 1], got {self.tail!r}")
        if self.start not in ("command", "ready"):
            raise InvalidArgumentError(f"start must be 'command' or 'ready', got {self.start!r}")
        check_controller(self.controller)

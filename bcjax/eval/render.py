"""Rendering a run: the Panda following the path, as a GIF, with mujoco.Renderer in a subprocess.

MUJOCO_GL must be set before mujoco is imported, and the process that renders
should not hold JAX's backend, so the frames are rendered by
``bcjax/eval/render_worker.py`` run as a script in a child process with the chosen
backend (the user's MUJOCO_GL first, then EGL, then OSMesa).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bcjax._util.errors import BcjaxError
from bcjax.robot.chain import N_JOINTS, PANDA_XML

#: The worker script, run as ``python render_worker.py MODE XML ...``.
WORKER = Path(__file__).with_name("render_worker.py")
GIF = "sim.gif"


class RenderError(BcjaxError, RuntimeError):
    """No OpenGL backend for mujoco.Renderer, or the renderer failed."""


_BACKENDS = ("egl", "osmesa")


def _render_cmd(mode: str, *args: str) -> list[str]:
    """A python command running bcjax/eval/render_worker.py as a script: it imports mujoco, numpy and PIL, not bcjax or jax."""
    return [sys.executable, str(WORKER), mode, str(PANDA_XML), *args]


def _gl_env(gl: str) -> dict:
    env = {**os.environ, "MUJOCO_GL": gl}
    if gl != os.environ.get("MUJOCO_GL"):
        env.pop("PYOPENGL_PLATFORM", None)  # mujoco sets the matching one
    return env


def find_gl_backend() -> str:
    """The first MUJOCO_GL backend that can render here (the user's MUJOCO_GL first).

    Raises:
        RenderError: Saying what was tried and what to install.
    """
    tried = []
    user = os.environ.get("MUJOCO_GL")
    for gl in ([user] if user else []) + [b for b in _BACKENDS if b != user]:
        r = subprocess.run(_render_cmd("probe"), env=_gl_env(gl), capture_output=True, text=True)
        if r.returncode == 0:
            return gl
        last = (r.stderr.strip().splitlines() or ["failed"])[-1]
        tried.append(f"MUJOCO_GL={gl} ({last[:120]})")
    raise RenderError(
        "--render needs an OpenGL backend for mujoco.Renderer and none works here; tried "
        + "; ".join(tried)
        + ". Install one (headless: `apt-get install libegl1 libgl1-mesa-dri` for EGL, which Mesa also runs in "
        "software, or `apt-get install libosmesa6` for OSMesa; or a GPU driver's libEGL), or run without --render"
    )


def _frames(t_grid: np.ndarray, qpos: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame times (F,) [s] at ``fps`` over t_grid and the joint angles (F, 7) interpolated there."""
    ts = np.arange(t_grid[0], t_grid[-1] + 1e-9, 1.0 / fps)
    return ts, np.stack([np.interp(ts, t_grid, qpos[:, j]) for j in range(N_JOINTS)], axis=-1)


def frame_targets(t: np.ndarray, x_ref: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """The reference point (F, 3) [m] at each frame time ts: x_ref (T, 3) at t (T,) interpolated, held at its
    ends (a closed-loop run's settling frames keep the last target)."""
    return np.stack([np.interp(ts, t, x_ref[:, k]) for k in range(3)], axis=-1)


def render_gif(metrics: dict, arrays: dict, fps: float = 20.0, size: tuple[int, int] = (320, 240)) -> bytes:
    """GIF bytes of the Panda following the path (simulated qpos where closed loop, else q_pred), each frame
    with the reference path, the hand's trace so far, the current target and its error (render_worker)."""
    gl = find_gl_backend()
    if "qpos_sim" in arrays:
        ts, q = _frames(arrays["t_sim"], arrays["qpos_sim"], fps)
    else:
        ts, q = _frames(arrays["t"], arrays["q_pred"], fps)
    target = frame_targets(np.asarray(arrays["t"], np.float64), np.asarray(arrays["x_ref"], np.float64), ts)
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "frames.npz", Path(tmp) / "sim.gif"
        np.savez(src, t=ts, q=q, target=target, x_ref=arrays["x_ref"], fps=fps, width=size[0], height=size[1])
        r = subprocess.run(_render_cmd("gif", str(src), str(dst)), env=_gl_env(gl), capture_output=True, text=True)
        if r.returncode != 0 or not dst.is_file():
            raise RenderError(f"rendering with MUJOCO_GL={gl} failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}")
        return dst.read_bytes()

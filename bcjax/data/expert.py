"""A recorded expert like the paper's: analytic-style IK with joint 7 swept over a coarse grid.

The behavioural-cloning paper's demonstrations came from an analytic IK
solver that (DESIGN.md, "Recorded demonstrations"):

1. holds the hand in one orientation, pointing straight down, for every
   sample, with the targets in one horizontal plane (z = 0.5 m);
2. resolves the redundancy by sweeping joint 7 over a coarse grid of about 50
   values across its range and keeping the first feasible solution, so joint
   7 takes few distinct values and nearest-neighbour targets can get joint
   vectors radians apart;
3. writes the samples in path order; some files carry joint 7 outside its
   limit (the same pose, 2 pi further round).

``record`` reproduces that numerically. For each grid value of q7 (ascending),
joints 1-6 solve the full hand pose (position plus the rotation R_base_ee of
the ready pose, whose z axis points down: 6 task rows, 6 free joints, so the
solution is locally unique like one branch of the analytic solver) from a
few fixed seeds, tried in order; the first (grid value, seed) that reaches
the pose within tolerance inside the limits is kept. Holding only the tool
axis would not do: joint 7 turns the hand about its own z axis, so it moves
neither the hand origin nor that axis and every grid value would be feasible.

``bcjax.data.audit.relabel`` repairs such labels for training (one consistent
redundancy branch, the tool axis held).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from bcjax._util.errors import InvalidArgumentError
from bcjax.data.audit import nearest_neighbours, wrap_into_limits
from bcjax.data.dataset import Dataset
from bcjax.eval import traj
from bcjax.ik_solver.solve import pose_task, task_step
from bcjax.robot.chain import N_JOINTS, Q_READY, Robot
from bcjax.robot.kinematics import fk_pose

#: Branch seeds [rad], tried in this order: the ready pose, then two other arm branches of the
#: hand-down pose (shoulder and elbow turned over; found by clustering full-pose solutions of
#: (0.4, 0, 0.5) m from random seeds).
SEEDS = np.array(
    [
        Q_READY,
        [1.2, 1.7, -2.3, -2.2, 1.2, 0.9, -0.3],
        [-1.2, 1.7, 2.3, -2.2, -1.2, 0.9, 1.9],
    ]
)


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Options of the recorded-expert generator.

    Attributes:
        n: Number of samples N.
        z: Height of the target plane [m].
        spacing: Arc-length gap between consecutive targets on a path [m].
        per_path: Samples taken from each path (its first ``per_path`` points).
        n_grid: Number of joint-7 grid values across its range.
        iters: Damped-least-squares iterations per (grid value, seed) solve.
        tol: Position tolerance of a feasible solution [m].
        tol_rot: Rotation tolerance of a feasible solution [rad].
        out_of_limit_frac: Fraction of samples written with joint 7 shifted by
            +2 pi (or -2 pi), outside its limit but the same pose.
        n_seeds: Seeds tried per grid value, in order (the first rows of ``SEEDS``).
        walk_through: Walk joint 7 on down the grid past infeasible values (the
            lowest of several feasible intervals) instead of stopping at the first.
        wide: Random paths and square centres over the whole paper box
            x 0.2..0.6, y -0.3..0.3 (else squares at (0.4, 0) only and the inset box).
        seed: Seed of the random paths and of the out-of-limit choice.
    """

    n: int = 2500
    z: float = 0.5
    spacing: float = 0.0005
    per_path: int = 500
    n_grid: int = 50
    iters: int = 60
    tol: float = 1e-5
    tol_rot: float = 1e-4
    out_of_limit_frac: float = 0.0
    n_seeds: int = 1
    walk_through: bool = True
    wide: bool = True
    seed: int = 0

    def __post_init__(self):
        for name in ("n", "per_path", "n_grid", "iters", "n_seeds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InvalidArgumentError(f"expert option {name} must be an integer >= 1, got {v!r}")
        for name in ("spacing", "tol", "tol_rot"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(f"expert option {name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.out_of_limit_frac <= 1.0:
            raise InvalidArgumentError(
                f"expert option out_of_limit_frac must be in [0, 1], got {self.out_of_limit_frac!r}"
            )


def _paths(cfg: ExpertConfig):
    """Squares and random paths in the plane z = cfg.z, alternating, endlessly."""
    sides, yaws = (0.10, 0.15, 0.20, 0.12), (0.0, np.radians(30.0), np.radians(15.0), np.radians(45.0))
    box = traj.DEFAULT_WORKSPACE if cfg.wide else traj.RANDOM_WORKSPACE
    ws = (box[0], box[1], (cfg.z - 0.1, cfg.z + 0.1))  # z is flattened after
    centres = [(0.4, 0.0), (0.35, 0.12), (0.45, -0.12), (0.4, 0.05)] if cfg.wide else [(0.4, 0.0)] * 4
    i = 0
    while True:
        k = i // 2
        if i % 2 == 0:
            c = centres[k % 4]
            yield traj.square(center=(c[0], c[1], cfg.z), side=sides[k % 4], yaw=yaws[k % 4]).x
        else:
            p = np.array(traj.random_path(cfg.seed * 1000 + k, workspace=ws, points=4000).x)
            p[:, 2] = cfg.z
            yield p
        i += 1


def targets(cfg: ExpertConfig) -> tuple[np.ndarray, np.ndarray]:
    """Targets in path order: (x (N, 3) [m], path index (N,) int).

    The first ``per_path`` points (``spacing`` apart) of each path, squares
    centred at (0.4, 0, z) of sides 0.10-0.20 m and yaws 0-45 degrees
    alternating with random paths (bcjax.eval.traj.random_path) in the plane.
    """
    xs, ids = [], []
    total = 0
    for i, p in enumerate(_paths(cfg)):
        pts = traj.resample(p, cfg.spacing)[: cfg.per_path]
        pts = pts[: cfg.n - total]
        xs.append(pts)
        ids.append(np.full(len(pts), i))
        total += len(pts)
        if total >= cfg.n:
            break
    x = np.concatenate(xs)
    x[:, 2] = cfg.z  # exactly one plane
    return x.astype(np.float32), np.concatenate(ids)


def hand_down_rotation(robot: Robot) -> np.ndarray:
    """R_base_ee of the ready pose (3, 3): hand z axis along (0, 0, -1) of the base."""
    return np.asarray(fk_pose(robot, jnp.asarray(Q_READY, jnp.float32))[1])


@functools.partial(jax.jit, static_argnames=("iters", "free7"))
def solve_pose(robot: Robot, x, r_target, q_init, q_rest, *, iters: int, free7: bool, k_null: float = 0.2):
    """Full-pose IK from q_init: all 7 joints (``free7``, with the null-space pull to q_rest) or joints 1-6.

    Args:
        robot: From ``load_panda``.
        x: Targets (n, 3) [m].
        r_target: Target rotation R_base_ee (3, 3).
        q_init: Seeds (n, 7) [rad]; with ``free7`` False column 6 stays fixed.
        q_rest: Rest postures (n, 7) [rad] of the null-space pull.
        iters: Damped-least-squares iterations.
        free7: Whether joint 7 moves.
        k_null: Null-space gain (irrelevant for 6 joints: no redundancy left).

    Returns:
        (q (n, 7) [rad] in limits, position error (n,) [m], rotation error (n,) [rad]).
    """
    free = jnp.asarray([1.0] * 6 + [1.0 if free7 else 0.0])
    r_target = jnp.asarray(r_target, jnp.float32)

    def one(xi, qi, ri):
        def body(_, q):
            e, jac, _, _ = pose_task(robot, q, xi, r_target, 0.1)
            return task_step(robot, q, e, jac, ri, free, k_null=k_null if free7 else 0.0, lam_min=1e-3, max_step=0.4)

        q = jax.lax.fori_loop(0, iters, body, qi)
        _, _, err, ang = pose_task(robot, q, xi, r_target, 0.1)
        return q, err, ang

    return jax.vmap(one)(x, q_init, q_rest)


def q7_grid(robot: Robot, n_grid: int) -> np.ndarray:
    """``n_grid`` joint-7 values evenly spaced across its range, ascending [rad]."""
    return np.linspace(float(robot.q_min[6]), float(robot.q_max[6]), n_grid)


def first_feasible(robot: Robot, x: np.ndarray, cfg: ExpertConfig, seed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lowest feasible grid value of joint 7 on the branch through ``seed``, and its solution.

    The branch is found as the analytic solver parametrises it: first the
    full pose with all 7 joints (pulled toward ``seed``), then joint 7 is
    walked down the grid from the grid value at or below that solution's q7,
    re-solving joints 1-6 at each value from the previous one; the walk ends
    where the pose is no longer reached inside the limits.

    Returns:
        (q (n, 7) [rad], grid index (n,) int; -1 and zeros where none is feasible).
    """
    n = len(x)
    r_t = hand_down_rotation(robot)
    grid = q7_grid(robot, cfg.n_grid)
    xj = jnp.asarray(x)
    rest = jnp.asarray(np.tile(np.asarray(seed, np.float32), (n, 1)))
    q, err, ang = solve_pose(robot, xj, r_t, rest, rest, iters=cfg.iters, free7=True)
    ok = np.asarray((err <= cfg.tol) & (ang <= cfg.tol_rot))
    k = np.clip(np.searchsorted(grid, np.asarray(q[:, 6]), side="right") - 1, 0, cfg.n_grid - 1)
    best_q = np.zeros((n, N_JOINTS), np.float32)
    best_g = np.full(n, -1)
    alive = ok.copy()
    q = np.asarray(q)
    while alive.any():
        q0 = q.copy()
        q0[:, 6] = grid[k]
        q, err, ang = solve_pose(robot, xj, r_t, jnp.asarray(q0), rest, iters=cfg.iters // 4, free7=False)
        q = np.asarray(q)
        feas = alive & np.asarray((err <= cfg.tol) & (ang <= cfg.tol_rot))
        best_q[feas], best_g[feas] = q[feas], k[feas]
        # Past an infeasible value the walk goes on from the clipped solve: the feasible
        # joint-7 set can be several intervals, and the sweep keeps the lowest.
        alive = (alive & (k > 0)) if cfg.walk_through else (feas & (k > 0))
        k = np.maximum(k - 1, 0)
    return best_q, best_g


def record(robot: Robot, cfg: ExpertConfig = ExpertConfig()) -> tuple[Dataset, dict]:
    """Generate a recorded-expert dataset in path order.

    For each target and each branch seed (``SEEDS[:n_seeds]``, in order) the
    lowest feasible joint-7 grid value is found (``first_feasible``); the
    first seed's solution is kept unless another branch reaches a lower grid
    value (grid-major, branch-minor order, as the analytic solver sweeps).

    Args:
        robot: From ``load_panda``.
        cfg: Generator options.

    Returns:
        (Dataset x (M, 3) [m], q (M, 7) [rad]; info dict). Targets for which
        no grid value is feasible are dropped (M <= cfg.n) and counted in
        info["dropped"]; info also has the grid index and branch chosen per
        sample, the path index, and the indices written out of limits.
    """
    x, path = targets(cfg)
    n = len(x)
    q_best = np.zeros((n, N_JOINTS), np.float32)
    g_best = np.full(n, np.iinfo(np.int64).max)
    s_best = np.full(n, -1)
    for si, seed in enumerate(SEEDS[: cfg.n_seeds]):
        q, g = first_feasible(robot, x, cfg, seed)
        better = (g >= 0) & (g < g_best)
        q_best[better], g_best[better], s_best[better] = q[better], g[better], si
    keep = s_best >= 0
    x, q_best, path = x[keep], q_best[keep], path[keep]
    rng = np.random.default_rng(cfg.seed)
    n_out = int(round(cfg.out_of_limit_frac * len(x)))
    out_idx = np.sort(rng.choice(len(x), n_out, replace=False)) if n_out else np.zeros(0, int)
    q_best = q_best.copy()
    q7 = q_best[out_idx, 6]
    q_best[out_idx, 6] = np.where(q7 < 0, q7 + 2 * np.pi, q7 - 2 * np.pi)  # same pose, outside [-2.90, 2.90]
    info = {
        "n": int(len(x)),
        "dropped": int((~keep).sum()),
        "grid_index": g_best[keep],
        "seed_index": s_best[keep],
        "path": path,
        "out_of_limit": out_idx,
    }
    return Dataset(x=x, q=q_best.astype(np.float32)), info


def nn_joint_jumps(ds: Dataset) -> np.ndarray:
    """For each sample, |q_i - q_j| [rad] (Euclidean) to its nearest neighbour j in x."""
    nn, _ = nearest_neighbours(ds.x)
    return np.linalg.norm(np.asarray(ds.q) - np.asarray(ds.q)[nn], axis=-1)


def statistics(ds: Dataset, robot: Robot | None = None) -> dict:
    """What makes a file look recorded: distinct joint-7 values and nearest-neighbour jump shares.

    With ``robot`` the labels are first wrapped into the limits by 2 pi shifts
    (so a shifted joint 7, the same pose, is no jump).
    """
    if robot is not None:
        ds = Dataset(ds.x, wrap_into_limits(ds.q, np.asarray(robot.q_min), np.asarray(robot.q_max)))
    jump = nn_joint_jumps(ds)
    return {
        "n": int(len(ds.x)),
        "distinct_q7": int(len(np.unique(np.round(np.mod(ds.q[:, 6] + np.pi, 2 * np.pi) - np.pi, 4)))),
        "nn_jump_0p5_4_frac": float(np.mean((jump >= 0.5) & (jump <= 4.0))),
        "nn_jump_over_0p5_frac": float(np.mean(jump >= 0.5)),
    }

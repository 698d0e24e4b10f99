"""The Panda's own geoms, read off the MuJoCo model, and the body poses that place them.

The browser view draws every visual geom of the MJCF (box, capsule, cylinder,
sphere, ellipsoid, mesh; planes as thin slabs) as a child of its body's frame,
and poses the body frames along a joint trajectory with CPU MuJoCo's
``mj_kinematics`` (``xpos``/``xquat``, the same chain bcjax.fk_pose walks in
JAX). Nothing here imports viser: the specs and poses are plain numpy, so the
tests inspect them without a server.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from bcjax._util.errors import InvalidArgumentError
from bcjax.robot.chain import N_JOINTS

#: Thickness of the slab drawn for a plane geom [m] (its top face is the plane).
PLANE_THICKNESS = 0.002
#: Plane geoms with a zero size (MuJoCo's "infinite" plane) are drawn this big [m] (half sizes).
PLANE_DEFAULT_HALF = 1.5

_KIND = {
    mujoco.mjtGeom.mjGEOM_PLANE: "plane",
    mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
    mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
    mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
    mujoco.mjtGeom.mjGEOM_BOX: "box",
    mujoco.mjtGeom.mjGEOM_MESH: "mesh",
}


@dataclasses.dataclass(frozen=True, eq=False)
class GeomSpec:
    """One visual geom of the model, in its body's frame.

    Attributes:
        index: Geom id in the MjModel.
        name: Geom name, or ``geom<index>`` where the MJCF gives none.
        body: Name of the body that carries it ("world" for the world body).
        body_id: Body id in the MjModel.
        kind: One of box, capsule, cylinder, sphere, ellipsoid, mesh, plane.
        size: MuJoCo's ``geom_size`` (3,) [m]: half sizes for boxes, (radius,
            half length) for capsules and cylinders, radius for spheres.
        pos: Position in the body frame (3,) [m].
        quat: Orientation in the body frame (4,), MuJoCo's (w, x, y, z).
        rgba: Colour (4,) in 0..1.
        vertices: Mesh vertices (V, 3) [m] in the geom frame (mesh only, else None).
        faces: Mesh triangles (F, 3) int32 (mesh only, else None).
    """

    index: int
    name: str
    body: str
    body_id: int
    kind: str
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgba: np.ndarray
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None

    @property
    def rgb255(self) -> tuple[int, int, int]:
        """Colour as 0..255 integers."""
        return tuple(int(round(255 * float(np.clip(c, 0.0, 1.0)))) for c in self.rgba[:3])


def _geom_rgba(m: mujoco.MjModel, g: int) -> np.ndarray:
    """The geom's colour: its material's where it has one and no rgba of its own, else geom_rgba."""
    rgba = np.array(m.geom_rgba[g], np.float64)
    mat = int(m.geom_matid[g])
    if mat >= 0 and np.allclose(rgba, (0.5, 0.5, 0.5, 1.0)):
        rgba = np.array(m.mat_rgba[mat], np.float64)
    return rgba


def robot_geoms(m: mujoco.MjModel, include_world: bool = True) -> list[GeomSpec]:
    """Visual geoms of a model, in body frames.

    Geoms with alpha 0 are skipped (invisible in MuJoCo too); unsupported types
    (height fields, SDFs) raise.

    Args:
        m: The CPU MuJoCo model (``bcjax.load_panda().mj_model``).
        include_world: Keep geoms of the world body (the floor plane).

    Returns:
        One GeomSpec per drawn geom, in model order.

    Raises:
        ValueError: For a geom type the view cannot draw.
    """
    out = []
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        if b == 0 and not include_world:
            continue
        rgba = _geom_rgba(m, g)
        if rgba[3] <= 0:
            continue
        gtype = int(m.geom_type[g])
        kind = _KIND.get(gtype)
        if kind is None:
            raise InvalidArgumentError(
                f"geom {g} ({m.geom(g).name or 'unnamed'}) has type {mujoco.mjtGeom(gtype).name}, "
                "which the view cannot draw"
            )
        verts = faces = None
        if kind == "mesh":
            mid = int(m.geom_dataid[g])
            va, vn = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
            fa, fn = int(m.mesh_faceadr[mid]), int(m.mesh_facenum[mid])
            verts = np.array(m.mesh_vert[va : va + vn], np.float64)
            faces = np.array(m.mesh_face[fa : fa + fn], np.int32)
        out.append(
            GeomSpec(
                index=g,
                name=m.geom(g).name or f"geom{g}",
                body=m.body(b).name or ("world" if b == 0 else f"body{b}"),
                body_id=b,
                kind=kind,
                size=np.array(m.geom_size[g], np.float64),
                pos=np.array(m.geom_pos[g], np.float64),
                quat=np.array(m.geom_quat[g], np.float64),
                rgba=rgba,
                vertices=verts,
                faces=faces,
            )
        )
    return out


def capsule_mesh(
    radius: float, half_length: float, sections: int = 24, rings: int = 6
) -> tuple[np.ndarray, np.ndarray]:
    """A capsule along z, centred at the origin (MuJoCo's capsule frame).

    Args:
        radius: Radius [m].
        half_length: Half the distance between the two cap centres [m].
        sections: Vertices around the axis.
        rings: Latitude rings per hemispherical cap.

    Returns:
        ``(vertices (V, 3) [m], faces (F, 3) int32)``, outward-facing triangles.
    """
    if not (radius > 0 and half_length >= 0):
        raise InvalidArgumentError(f"capsule needs radius > 0 and half_length >= 0, got {radius}, {half_length}")
    phi = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    # Latitudes from the top pole to the bottom pole; the two equator rings are
    # shifted by +-half_length (that gap is the cylindrical part).
    lat_top = np.linspace(np.pi / 2, 0.0, rings + 1)[1:]  # excludes the pole
    lat_bot = np.linspace(0.0, -np.pi / 2, rings + 1)[:-1]  # excludes the pole
    rows = [(la, half_length) for la in lat_top] + [(la, -half_length) for la in lat_bot]
    verts = [(0.0, 0.0, half_length + radius)]
    for la, dz in rows:
        c, s = np.cos(la), np.sin(la)
        verts += [(radius * c * np.cos(p), radius * c * np.sin(p), dz + radius * s) for p in phi]
    verts.append((0.0, 0.0, -half_length - radius))
    v = np.array(verts, np.float64)
    n, last = sections, len(verts) - 1
    f = []
    for k in range(n):  # top fan
        f.append((0, 1 + k, 1 + (k + 1) % n))
    for r in range(len(rows) - 1):
        a, b = 1 + r * n, 1 + (r + 1) * n
        for k in range(n):
            k1 = (k + 1) % n
            f.append((a + k, b + k, b + k1))
            f.append((a + k, b + k1, a + k1))
    base = 1 + (len(rows) - 1) * n
    for k in range(n):  # bottom fan
        f.append((base + k, last, base + (k + 1) % n))
    return v, np.array(f, np.int32)


def body_poses(m: mujoco.MjModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses of every body along a joint trajectory, from CPU MuJoCo's mj_kinematics.

    Args:
        m: The CPU MuJoCo model.
        q: Joint angles, shape (T, 7) or (7,) [rad]; further qpos entries (if the
            model has any) stay at qpos0.

    Returns:
        ``(xpos (T, nbody, 3) [m], xquat (T, nbody, 4) (w, x, y, z))``, base frame;
        a (7,) input gives (nbody, 3) and (nbody, 4).
    """
    q = np.asarray(q, np.float64)
    single = q.ndim == 1
    q2 = q[None] if single else q
    if q2.ndim != 2 or q2.shape[1] != N_JOINTS:
        raise InvalidArgumentError(f"q must have shape (T, {N_JOINTS}) [rad], got {q.shape}")
    if not np.all(np.isfinite(q2)):
        raise InvalidArgumentError("q holds NaN or inf")
    d = mujoco.MjData(m)
    xpos = np.empty((len(q2), m.nbody, 3))
    xquat = np.empty((len(q2), m.nbody, 4))
    for i, qi in enumerate(q2):
        d.qpos[:N_JOINTS] = qi
        mujoco.mj_kinematics(m, d)
        xpos[i], xquat[i] = d.xpos, d.xquat
    return (xpos[0], xquat[0]) if single else (xpos, xquat)


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) (w, x, y, z)."""
    q = np.asarray(quat, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def geom_world_pose(spec: GeomSpec, xpos: np.ndarray, xquat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World pose of a geom from its body's pose, the composition the scene graph performs.

    Args:
        spec: The geom.
        xpos: Body positions (..., nbody, 3) [m].
        xquat: Body orientations (..., nbody, 4).

    Returns:
        ``(position (..., 3) [m], rotation (..., 3, 3))``.
    """
    r_body = quat_to_mat(xquat[..., spec.body_id, :])
    p = xpos[..., spec.body_id, :] + np.einsum("...ij,j->...i", r_body, spec.pos)
    return p, r_body @ quat_to_mat(spec.quat)


def box_edges(lo, hi) -> np.ndarray:
    """The 12 edges of an axis-aligned box as segments (12, 2, 3) [m]."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[(hi if (k >> a) & 1 else lo)[a] for a in range(3)] for k in range(8)])
    edges = [(i, i | (1 << a)) for i in range(8) for a in range(3) if not (i >> a) & 1]
    return np.stack([corners[[i, j]] for i, j in edges])


def polyline_segments(x: np.ndarray) -> np.ndarray:
    """Consecutive segments (N - 1, 2, 3) of a polyline (N, 3) [m]."""
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < 2:
        raise InvalidArgumentError(f"a polyline needs shape (N >= 2, 3), got {x.shape}")
    return np.stack([x[:-1], x[1:]], axis=1)

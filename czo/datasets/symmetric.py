"""A generated collection of a mirror-symmetric shape, with exact ground truth and its mirror.

The shapes of :mod:`czo.datasets.synthetic` are asymmetric by design; this collection is
the opposite test case, the one that makes descriptor-based maps ambiguous: every shape is a
near-isometric pose of one surface that is symmetric under the mirror ``z -> -z`` (like the
left/right symmetry of a human or an animal), so the true map ``T_ij`` and the mirrored map
``M_ij = T_ij o mirror`` are both near-isometries and no intrinsic descriptor tells them
apart; only orientation does (``M_ij`` reverses it).

Construction
------------
* **Rest surface.**  A star-shaped surface over the unit sphere: ``u -> a * r(u) * u`` with
  semi-axes ``a = (2.2, 1.0, 0.9)`` and ``r(u) = 1 + sum_b h_b exp(-|u - c_b|^2 / 2 w_b^2)``,
  bumps of different sizes: a "head" and a "tail" on the mirror plane ``z = 0`` and two
  mirrored pairs ("arms", "legs").  The mirror ``z -> -z`` of the parameter sphere is its
  only symmetry.
* **Poses.**  :class:`czo.datasets.synthetic.Pose` (the long axis ``x`` swept along a curve
  with a twist), which bends the surface near-isometrically and breaks the extrinsic
  symmetry, not the intrinsic one.
* **Triangulation.**  Per shape, its own random parameter points with density proportional
  to the area element (rejection sampling), a few Lloyd-type steps on the sphere, and the
  convex hull of the sphere points, oriented outward.

All meshes are area-normalised; shape ``i`` depends only on ``(seed, i)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from czo.datasets.synthetic import Pose
from czo.geometry.mesh import Mesh, normalize_area

__all__ = ["SymmetricCollection", "make_symmetric_collection", "MIRROR"]

MIRROR = np.array([1.0, 1.0, -1.0])  # the symmetry of the parameter sphere: z -> -z

_AXES = np.array([2.2, 1.0, 0.9])
# Bumps: direction on the sphere (mirrored to -z unless on the plane), height, width.
_BUMPS = (
    ((1.0, 0.0, 0.0), 0.5, 0.35),
    ((0.3, 0.55, 0.75), 0.9, 0.28),
    ((-0.75, -0.2, 0.6), 1.0, 0.3),
    ((-0.2, -0.95, 0.0), 0.35, 0.3),
)
_LLOYD_STEPS = 5


def _bumps() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    centres, heights, widths = [], [], []
    for direction, h, w in _BUMPS:
        d = np.asarray(direction) / np.linalg.norm(direction)
        for c in (d, d * MIRROR) if d[2] != 0 else (d,):
            centres.append(c)
            heights.append(h)
            widths.append(w)
    return np.array(centres), np.array(heights), np.array(widths)


def rest_surface(u: np.ndarray) -> np.ndarray:
    """Points ``(n, 3)`` of the rest surface at unit-sphere parameter points ``u (n, 3)``."""
    c, h, w = _bumps()
    d2 = ((u[:, None, :] - c[None]) ** 2).sum(axis=2)
    r = 1.0 + (h * np.exp(-0.5 * d2 / w**2)).sum(axis=1)
    return u * r[:, None] * _AXES


def _hull_faces(u: np.ndarray) -> np.ndarray:
    faces = ConvexHull(u).simplices.astype(np.int64)
    normal = np.cross(u[faces[:, 1]] - u[faces[:, 0]], u[faces[:, 2]] - u[faces[:, 0]])
    flip = np.einsum("ij,ij->i", normal, u[faces[:, 0]]) < 0
    faces[flip] = faces[flip][:, ::-1]
    return faces


def _area_element(u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Surface area of a small parameter patch at each ``u`` (up to a common factor)."""
    eps = 1e-4
    t1 = np.cross(u, rng.normal(size=u.shape))
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(u, t1)

    def on(v: np.ndarray) -> np.ndarray:
        return rest_surface(v / np.linalg.norm(v, axis=1, keepdims=True))

    x = on(u)
    return np.linalg.norm(np.cross(on(u + eps * t1) - x, on(u + eps * t2) - x), axis=1)


def _triangulation(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Parameter points ``(n, 3)`` spread evenly over the surface, and their faces."""
    kept: list[np.ndarray] = []
    while sum(len(k) for k in kept) < n:
        u = rng.normal(size=(4 * n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        a = _area_element(u, rng)
        kept.append(u[rng.random(len(u)) < a / a.max()])
    u = np.concatenate(kept)[:n]
    for _ in range(_LLOYD_STEPS):
        faces = _hull_faces(u)
        centre = u[faces].mean(axis=1)
        acc = np.zeros_like(u)
        np.add.at(acc, faces.ravel(), np.repeat(centre, 3, axis=0))
        u = u + acc / np.bincount(faces.ravel(), minlength=n)[:, None]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, _hull_faces(u)


@dataclass(frozen=True, eq=False)
class SymmetricCollection:
    """Area-normalised poses of the mirror-symmetric surface, with their parameterisation.

    Attributes
    ----------
    meshes : list of Mesh, named ``"sym_00"``, ``"sym_01"``, ...
    params : list of ndarray, shape (n_i, 3): the unit-sphere parameter point of each vertex.
    poses : list of Pose.
    """

    meshes: list[Mesh]
    params: list[np.ndarray]
    poses: list[Pose]

    def embed(self, j: int, u: np.ndarray) -> np.ndarray:
        """Points ``(n, 3)`` of shape ``j`` at parameter points ``u (n, 3)``."""
        return self.meshes[j].scale * self.poses[j].deform(rest_surface(u))

    def ground_truth(self, i: int, j: int, *, mirrored: bool = False) -> np.ndarray:
        """True map ``T_ij : S_i -> S_j`` (``(n_i,)`` int64), or with ``mirrored`` the mirror map
        ``M_ij`` (each vertex to the mirror image of its true partner).

        Vertex ``p`` goes to the vertex of ``S_j`` nearest to the exact image point.
        """
        u = self.params[i] * MIRROR if mirrored else self.params[i]
        _, idx = cKDTree(self.meshes[j].vertices).query(self.embed(j, u))
        return idx.astype(np.int64)


def make_symmetric_collection(
    n_shapes: int = 6, n_vertices: int = 1500, seed: int = 0, *, bend: float = 1.0
) -> SymmetricCollection:
    """Generate ``n_shapes`` independently triangulated poses of the mirror-symmetric surface.

    Parameters
    ----------
    n_shapes : number of shapes.
    n_vertices : mean vertex count; each shape draws its own within +-10 %.
    seed : random seed; shape ``i`` depends only on ``(seed, i)``.
    bend : pose strength, as in :func:`czo.datasets.synthetic.make_collection`.

    Returns
    -------
    SymmetricCollection
    """
    if n_shapes < 1 or n_vertices < 100:
        raise ValueError(f"need n_shapes >= 1 and n_vertices >= 100, got {n_shapes}, {n_vertices}")
    meshes, params, poses = [], [], []
    for i, child in enumerate(np.random.SeedSequence(seed).spawn(n_shapes)):
        rng = np.random.default_rng(child)
        pose = Pose.random(rng, bend)
        u, faces = _triangulation(rng, int(round(n_vertices * rng.uniform(0.9, 1.1))))
        meshes.append(
            normalize_area(Mesh(pose.deform(rest_surface(u)), faces, name=f"sym_{i:02d}"))
        )
        params.append(u)
        poses.append(pose)
    return SymmetricCollection(meshes, params, poses)

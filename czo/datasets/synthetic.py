"""A generated mesh collection with exact ground-truth correspondences.

Every shape is a near-isometric *pose* of one fixed, asymmetric, genus-0 surface, triangulated
independently.  The shared parameter domain is the unit sphere: shape ``i`` is
``F_i(u) = scale_i * pose_i(rest_surface(u))`` for ``u`` on ``S^2``, and every vertex carries
its parameter point, so the true image of any point on any other shape is known exactly.

The surface, its poses and triangulations are built in :mod:`czo.datasets.surface`.  Each
shape draws its own vertex count (``n_vertices`` +- 10 %), pose and parameter points, so no
two shapes share a triangulation.

All shapes are returned **area-normalised** (total area 1,
:func:`czo.geometry.mesh.normalize_area`);
``Mesh.scale`` holds the factor.  Everything is deterministic given the seed, and shape ``i``
depends only on ``(seed, i)``, not on ``n_shapes``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from czo.datasets.surface import Pose, relaxed_triangulation, rest_surface
from czo.geometry.mesh import Mesh, normalize_area
from czo.io.atomic import atomic_write_text
from czo.io.meshes import save_off

__all__ = ["SyntheticCollection", "make_collection", "make_pair", "write_collection"]

_TEMPLATE_STREAM = 7919  # separate random stream for template points


@dataclass(frozen=True, eq=False)
class SyntheticCollection:
    """Area-normalised near-isometric shapes with their exact parameterisation.

    Attributes
    ----------
    meshes : list of Mesh
        Named ``"shape_00"``, ``"shape_01"``, ...; total area 1 each.
    params : list of ndarray, shape (n_i, 3)
        Unit-sphere parameter point of every vertex of shape ``i``.
    seed : int
        Seed the collection was generated from.
    poses : list of Pose
        Deformation of each shape; vertices are ``scale_i * pose_i.deform(rest_surface(u))``.
    """

    meshes: list[Mesh]
    params: list[np.ndarray]
    seed: int
    poses: list[Pose]

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.meshes]

    def _check(self, *indices: int) -> None:
        for i in indices:
            if not 0 <= i < len(self.meshes):
                raise ValueError(
                    f"shape index {i} out of range (collection has {len(self.meshes)} shapes)"
                )

    def embed(self, j: int, u: np.ndarray) -> np.ndarray:
        """Points ``(n, 3)`` of shape ``j`` (area-normalised) at parameter points ``u (n, 3)``."""
        self._check(j)
        return self.meshes[j].scale * self.poses[j].deform(rest_surface(u))

    def _nearest(self, j: int, u: np.ndarray) -> np.ndarray:
        _, idx = cKDTree(self.meshes[j].vertices).query(self.embed(j, u))
        return idx.astype(np.int64)

    def ground_truth(self, i: int, j: int) -> np.ndarray:
        """True point-wise map ``T_ij : S_i -> S_j``, shape ``(n_i,)`` int64.

        Vertex ``p`` of ``S_i`` goes to the vertex of ``S_j`` nearest (in 3-D) to the exact
        image point ``F_j(u_p)``.  ``ground_truth(i, i)`` is the identity.
        """
        self._check(i, j)
        return self._nearest(j, self.params[i])

    def rotated_map(
        self, i: int, j: int, angle: float, axis: ArrayLike | None = None
    ) -> np.ndarray:
        """A smooth but globally wrong map ``S_i -> S_j``, shape ``(n_i,)`` int64.

        The ground truth composed with a rotation of the parameter sphere by ``angle`` radians
        about ``axis`` (default the long axis ``x``).  About the long axis it is nearly an
        isometry of the underlying capsule, so it is plausible yet wrong on every bump.
        """
        self._check(i, j)
        axis = np.array([1.0, 0.0, 0.0]) if axis is None else np.asarray(axis, dtype=np.float64)
        norm = np.linalg.norm(axis)
        if axis.shape != (3,) or not norm > 0:
            raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
        rot = Rotation.from_rotvec(float(angle) * axis / norm)
        return self._nearest(j, rot.apply(self.params[i]))

    def noisy_map(self, i: int, j: int, noise: float, rng: np.random.Generator | int) -> np.ndarray:
        """The ground truth with per-vertex random errors, shape ``(n_i,)`` int64.

        Each image is a uniformly random vertex of ``S_j`` within Euclidean distance ``noise``
        (area-normalised units; 0.05 is moderate) of the true image point; where that ball
        holds no vertex the ground-truth vertex is kept.
        """
        self._check(i, j)
        if not noise >= 0:
            raise ValueError(f"noise must be >= 0, got {noise}")
        rng = np.random.default_rng(rng)
        points = self.embed(j, self.params[i])
        tree = cKDTree(self.meshes[j].vertices)
        out = tree.query(points)[1].astype(np.int64)
        balls = tree.query_ball_point(points, r=noise, return_sorted=True)
        pick = rng.random(len(balls))
        for p, ball in enumerate(balls):
            if ball:
                out[p] = ball[int(pick[p] * len(ball))]
        return out

    def template_correspondence(self, n_points: int = 1000) -> list[np.ndarray]:
        """Template ground truth: per shape, ``(n_points,)`` int64 vertex ids.

        Entry ``k`` is, on every shape, the vertex nearest to the image of the same parameter
        point; the points are evenly spaced over the surface (blue noise fixed by ``seed``), so
        two entries rarely share a vertex.
        """
        # Fewer points can all fall on one side of the elongated body; Qhull then fails.
        if n_points < 10:
            raise ValueError(f"n_points must be >= 10, got {n_points}")
        rng = np.random.default_rng([self.seed, _TEMPLATE_STREAM])
        u = relaxed_triangulation(rng, n_points)[0]
        return [self._nearest(j, u) for j in range(len(self.meshes))]


def _make_shape(
    rng: np.random.Generator, n_vertices: int, pose: Pose, name: str
) -> tuple[Mesh, np.ndarray]:
    n = int(round(n_vertices * rng.uniform(0.9, 1.1)))
    u, faces = relaxed_triangulation(rng, n)
    mesh = normalize_area(Mesh(pose.deform(rest_surface(u)), faces, name=name))
    return mesh, u


def _seed_sequence(n_vertices: int, seed: int, bend: float = 0.0) -> np.random.SeedSequence:
    if n_vertices < 100:
        raise ValueError(f"n_vertices must be >= 100, got {n_vertices}")
    if not 0.0 <= bend <= 3.0:
        raise ValueError(f"bend must be in [0, 3] (larger bends self-intersect), got {bend}")
    return np.random.SeedSequence(seed)


def make_collection(
    n_shapes: int = 10, n_vertices: int = 5000, seed: int = 0, *, bend: float = 1.0
) -> SyntheticCollection:
    """Generate ``n_shapes`` independently triangulated near-isometric poses.

    Parameters
    ----------
    n_shapes : number of shapes.
    n_vertices : mean vertex count; each shape draws its own count within +-10 %.
    seed : random seed; shape ``i`` depends only on ``(seed, i)``.
    bend : scales the curvature and twist of the poses, in ``[0, 3]``; 0 gives the rest
        shape for every shape.  At ``bend=1`` edge lengths differ from the rest shape by 2-3 %
        on average (up to about 25 % at the tip of the largest bump).

    Returns
    -------
    SyntheticCollection
        Area-normalised meshes (total area 1) with their parameter points.
    """
    if n_shapes < 1:
        raise ValueError(f"n_shapes must be >= 1, got {n_shapes}")
    seq = _seed_sequence(n_vertices, seed, bend)
    meshes, params, poses = [], [], []
    for i, child in enumerate(seq.spawn(n_shapes)):
        rng = np.random.default_rng(child)
        pose = Pose.random(rng, bend)
        mesh, u = _make_shape(rng, n_vertices, pose, f"shape_{i:02d}")
        meshes.append(mesh)
        params.append(u)
        poses.append(pose)
    return SyntheticCollection(meshes, params, seed, poses)


def make_pair(n_vertices: int = 5000, seed: int = 0) -> SyntheticCollection:
    """Two independent triangulations (different vertex sets and counts) of the same pose.

    The pose is that of shape 0 of ``make_collection(seed=seed)``; both meshes are
    area-normalised.
    """
    children = [np.random.default_rng(c) for c in _seed_sequence(n_vertices, seed).spawn(2)]
    pose = Pose.random(children[0])
    shapes = [
        _make_shape(rng, n_vertices, pose, f"shape_{k:02d}") for k, rng in enumerate(children)
    ]
    return SyntheticCollection([m for m, _ in shapes], [u for _, u in shapes], seed, [pose, pose])


_DATASET_TOML = """name = "synthetic"
meshes = "meshes/*.off"
[ground_truth]
kind = "template"
files = "corres/{name}.vts"
base = 1
"""


def write_collection(
    coll: SyntheticCollection, folder: str | Path, n_template_points: int = 1000
) -> Path:
    """Write the collection as a dataset folder and return the folder path.

    Layout: ``meshes/<name>.off``, ``corres/<name>.vts`` (template correspondence, 1-based
    vertex ids, one per line) and ``dataset.toml`` describing both.  Files are written to a
    temporary name and renamed, so a reader never sees a partial file.
    """
    folder = Path(folder)
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    (folder / "corres").mkdir(parents=True, exist_ok=True)
    template = coll.template_correspondence(n_template_points)
    for mesh, ids in zip(coll.meshes, template, strict=True):
        save_off(folder / "meshes" / f"{mesh.name}.off", mesh.vertices, mesh.faces)
        atomic_write_text(
            folder / "corres" / f"{mesh.name}.vts", "".join(f"{v}\n" for v in (ids + 1).tolist())
        )
    atomic_write_text(folder / "dataset.toml", _DATASET_TOML)
    return folder

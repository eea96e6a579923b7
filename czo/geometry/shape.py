"""A shape ready for refinement: its mesh, eigenbasis and farthest-point samples."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

from czo.geometry.mesh import Mesh
from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.spectral import Basis, compute_basis
from czo.parallel import iter_tasks


@dataclass(frozen=True, eq=False)
class Shape:
    """One shape of a collection, ready for refinement.

    Attributes
    ----------
    mesh : Mesh (area-normalised)
    basis : Basis with at least ``k_final`` eigenpairs
    samples : (n_samples,) int64 farthest-point sample indices
    """

    mesh: Mesh
    basis: Basis
    samples: np.ndarray

    @property
    def name(self) -> str:
        return self.mesh.name

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices


def prepare_shapes(
    meshes: Sequence[Mesh],
    k: int,
    *,
    n_samples: int | None = 1000,
    seed: int = 0,
    laplacian: str = "cotan",
    cache: bool | str = True,
    executor: Executor | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> list[Shape]:
    """Eigenbases (cached) and farthest-point samples for every mesh, one task per shape.

    Meshes are used as given: normalise them to unit area first
    (:func:`czo.geometry.mesh.normalize_area`) so eigenvalues are comparable across shapes.
    """

    def one(mesh: Mesh) -> Shape:
        basis = compute_basis(mesh, k, laplacian=laplacian, cache=cache)
        if n_samples is None or n_samples >= mesh.n_vertices:
            samples = np.arange(mesh.n_vertices)
        else:
            samples = farthest_point_sampling(mesh.vertices, n_samples, seed=seed)
        return Shape(mesh, basis, samples)

    results = iter_tasks(one, meshes, executor)
    return list(progress(results) if progress is not None else results)

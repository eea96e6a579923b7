"""A shape ready for refinement: its mesh, eigenbasis and farthest-point samples."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from czo.geometry.mesh import Mesh, as_mesh, unit_area
from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.spectral import Basis, basis_in_cache, compute_basis
from czo.io.meshes import load_mesh
from czo.maps.knn import PRUNE_MIN_POINTS, Patches, patches_from_positions
from czo.parallel import iter_in_processes, iter_tasks, process_count
from czo.validation import check_indices


@dataclass(frozen=True, eq=False)
class Shape:
    """One shape of a collection, ready for refinement.

    Attributes
    ----------
    mesh : Mesh (area-normalised)
    basis : Basis with at least ``k_final`` eigenpairs, one row per vertex of ``mesh``
    samples : (n_samples,) int64 farthest-point sample indices, distinct

    Raises
    ------
    TypeError, ValueError
        On construction, for a basis or samples that do not fit the mesh (samples: a
        :class:`~czo.errors.MapError` from :func:`czo.validation.check_indices`).
    """

    mesh: Mesh
    basis: Basis
    samples: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, Mesh) or not isinstance(self.basis, Basis):
            raise TypeError(
                f"Shape(mesh, basis, samples) takes a czo.Mesh and a czo.Basis, got "
                f"{type(self.mesh).__name__} and {type(self.basis).__name__}"
            )
        n = self.mesh.n_vertices
        if self.basis.n_vertices != n:
            raise ValueError(
                f"shape {self.name!r}: basis has {self.basis.n_vertices} rows for {n} vertices"
            )
        s = check_indices(self.samples, n, f"shape {self.name!r}: samples")
        if s.size == 0 or np.unique(s).size != s.size:
            raise ValueError(f"shape {self.name!r}: samples must be distinct, and at least one")
        object.__setattr__(self, "samples", s)

    @property
    def name(self) -> str:
        return self.mesh.name

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices


PATCH_VERTICES = 8
"""Vertices per patch of :func:`mesh_patches`: the fastest pruned search on 5k-vertex shapes
at ``k = 100`` (7–8; 10 was 10–20 % slower, 5 and 12 slower still: docs/benchmarks.md,
"Pruned nearest neighbours")."""


def mesh_patches(mesh: Mesh) -> Patches | None:
    """Surface patches of about :data:`PATCH_VERTICES` vertices, the index of a pruned
    search among the mesh's vertices, e.g. rows of its eigenbasis
    (:func:`czo.maps.knn.nearest_neighbors_pruned`; built by
    :func:`czo.maps.knn.patches_from_positions`, about 6 ms for 5k vertices).

    Returns
    -------
    Patches or None
        Of the ``n_vertices`` rows; ``None`` below :data:`czo.maps.knn.PRUNE_MIN_POINTS`
        vertices, where the full search is faster (the callers then search in full).
    """
    if mesh.n_vertices < PRUNE_MIN_POINTS:
        return None
    return patches_from_positions(mesh.vertices, mesh.n_vertices // PATCH_VERTICES)


def _as_unit_mesh(item, t: int) -> Mesh:
    """Item ``t`` of ``prepare_shapes``' input as an area-normalised, named :class:`Mesh`."""
    if isinstance(item, (str, os.PathLike)):
        mesh = load_mesh(item)
    else:
        mesh = as_mesh(item, f"meshes[{t}]")
    if not mesh.name:
        mesh = replace(mesh, name=f"shape_{t}")
    return unit_area(mesh)


def prepare_shapes(
    meshes: Sequence,
    k: int,
    *,
    n_samples: int | None = 1000,
    seed: int = 0,
    laplacian: str = "cotan",
    cache: bool | str | os.PathLike = True,
    executor: Executor | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> list[Shape]:
    """Eigenbases (cached) and farthest-point samples for every mesh, one task per shape.

    Parameters
    ----------
    meshes : :class:`Mesh` objects, or anything :func:`czo.geometry.mesh.as_mesh` takes
        (``trimesh.Trimesh``, ``(vertices, faces)``), or mesh file paths.  Each is scaled to
        unit total area if it is not (the factor is kept in ``Shape.mesh.scale``), so that
        eigenvalues and functional maps are comparable across shapes; an unnamed mesh is
        called ``shape_{t}`` after its position.
    k : number of eigenpairs (at least the ``k_final`` of the refinement).
    n_samples : farthest-point samples per shape (all vertices when ``None`` or larger
        than the mesh); a refinement to ``k_final`` needs at least ``k_final``.
    seed : seed of the first sample.
    laplacian, cache : see :func:`czo.geometry.spectral.compute_basis`.
    executor, progress : see :func:`czo.parallel.iter_tasks`; ``progress`` wraps the results.
        With the default ``executor=None`` or a ``ThreadPoolExecutor``, bases that are
        not cached and add up to at least :data:`PROCESS_MIN_WORK` (``vertices x k``)
        are computed in worker processes (joblib's loky executor), as many as the pool's
        threads (:func:`czo.parallel.process_count`: ``n_cores()`` by default), smaller
        jobs in the threads; the shapes are the same to the last bit either way, and the
        workers' warnings are raised here.

    Raises
    ------
    TypeError
        An item that is no mesh (the message says what to pass).
    """
    if isinstance(meshes, (Mesh, str, os.PathLike)) or not isinstance(meshes, Sequence):
        raise TypeError(f"prepare_shapes takes a list of meshes, got a {type(meshes).__name__}")
    if n_samples is not None and (
        isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 1
    ):
        raise ValueError(f"n_samples must be an integer >= 1 or None, got {n_samples!r}")
    unit = [_as_unit_mesh(m, t) for t, m in enumerate(meshes)]
    # A partial, not a closure: worker processes (and a user's process pool) pickle it.
    task = partial(
        _prepare_one, k=k, n_samples=n_samples, seed=seed, laplacian=laplacian, cache=cache
    )
    workers = _process_workers(unit, k, laplacian, cache, executor)
    if workers:
        results = iter_in_processes(task, [(mesh,) for mesh in unit], workers)
    else:
        results = iter_tasks(task, unit, executor)
    return list(progress(results) if progress is not None else results)


PROCESS_MIN_WORK = 5_000_000
"""Least ``vertices x k``, summed over the shapes whose basis is not cached, for which
:func:`prepare_shapes` (default executor or a thread pool) computes the bases in worker
processes.  ARPACK's wrapper holds the GIL, so threads did not run in parallel: 8 shapes of
2000 vertices at ``k = 100`` took 2.44 s serially, 2.35 s on two threads and 1.25 s in two
processes.  A worker process takes about a second to start, which is why small jobs stay
in threads."""


def _prepare_one(
    mesh: Mesh, k: int, n_samples: int | None, seed: int, laplacian: str, cache
) -> Shape:
    basis = compute_basis(mesh, k, laplacian=laplacian, cache=cache)
    if n_samples is None or n_samples >= mesh.n_vertices:
        samples = np.arange(mesh.n_vertices)
    else:
        samples = farthest_point_sampling(mesh.vertices, n_samples, seed=seed)
    return Shape(mesh, basis, samples)


def _process_workers(meshes: Sequence[Mesh], k: int, laplacian: str, cache, executor) -> int:
    """Worker processes for the bases to compute (0: none, they are too little work or the
    executor places its tasks itself; :func:`czo.parallel.process_count`)."""
    if not process_count(executor, len(meshes)):
        return 0
    todo = [m for m in meshes if not basis_in_cache(m, k, laplacian=laplacian, cache=cache)]
    if sum(m.n_vertices for m in todo) * k < PROCESS_MIN_WORK:
        return 0
    return process_count(executor, len(todo))

"""Laplace–Beltrami eigenbases, with an on-disk cache.

:func:`compute_basis` solves ``L phi = lambda M phi`` for the first ``k`` eigenpairs by
shift-invert Lanczos (ARPACK through :func:`scipy.sparse.linalg.eigsh` with a small
negative shift and a fixed start vector, so runs are reproducible).  Eigenvalues are
sorted ascending and eigenvectors are M-orthonormal: ``evecs.T @ (mass[:, None] * evecs) = I``.

The cache directory is ``$CZO_CACHE`` (default ``~/.cache/czo``); entries are keyed by a
hash of the mesh arrays, ``k`` and the Laplacian kind, and written atomically.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as sla

from czo.geometry.laplacian import laplacian_and_mass
from czo.geometry.mesh import Mesh, mesh_hash
from czo.io.atomic import atomic_write

__all__ = ["Basis", "compute_basis", "default_cache_dir", "CACHE_VERSION"]

CACHE_VERSION = 1


@dataclass(frozen=True, eq=False)
class Basis:
    """First ``k`` Laplace–Beltrami eigenpairs of one shape.

    Attributes
    ----------
    evals : ndarray, shape (k,)
        Ascending eigenvalues.
    evecs : ndarray, shape (n_vertices, k)
        M-orthonormal eigenvectors (columns).
    mass : ndarray, shape (n_vertices,)
        Diagonal of the lumped mass matrix.
    """

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray

    @property
    def k(self) -> int:
        return int(self.evals.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.evecs.shape[0])

    def truncate(self, k: int) -> Basis:
        """The first ``k`` eigenpairs."""
        if k > self.k:
            raise ValueError(f"basis has {self.k} eigenpairs, asked for {k}")
        return Basis(self.evals[:k], self.evecs[:, :k], self.mass)


def default_cache_dir() -> Path:
    return Path(os.environ.get("CZO_CACHE", Path.home() / ".cache" / "czo"))


def _cache_path(cache_dir: Path, mesh: Mesh, k: int, kind: str) -> Path:
    key = mesh_hash(mesh.vertices, mesh.faces)[:32]
    return cache_dir / f"basis-v{CACHE_VERSION}-{kind}-k{k}-{key}.npz"


def _solve(mesh: Mesh, k: int, kind: str) -> Basis:
    n = mesh.n_vertices
    if k >= n - 1:
        raise ValueError(f"{mesh.name or 'mesh'}: k={k} eigenpairs need more than {k + 1} vertices")
    L, M = laplacian_and_mass(mesh.vertices, mesh.faces, kind)
    mass = M.diagonal().astype(np.float64)
    if not np.all(mass > 0):
        raise ValueError(f"{mesh.name or 'mesh'}: some vertices have zero mass")
    # The shift scales with the spectrum so it stays "small" for any mesh scale.
    sigma = -1e-3 * float(L.diagonal().mean() / mass.mean())
    v0 = np.random.default_rng(0).standard_normal(n)
    try:
        evals, evecs = sla.eigsh(L.tocsc(), k=k, M=M.tocsc(), sigma=sigma, which="LM", v0=v0)
    except (sla.ArpackError, sla.ArpackNoConvergence, RuntimeError) as exc:
        # A singular shifted operator or a stalled Lanczos run: name the mesh, not ARPACK.
        hint = " (try the robust Laplacian)" if kind == "cotan" else ""
        raise ValueError(
            f"{mesh.name or 'mesh'}: the eigensolver failed on its {kind} Laplacian{hint}: {exc}"
        ) from exc
    order = np.argsort(evals)
    evals, evecs = evals[order], evecs[:, order]
    # Fix the sign of each eigenvector so results do not depend on ARPACK internals.
    flip = np.sign(evecs[np.argmax(np.abs(evecs), axis=0), np.arange(k)])
    evecs = evecs * flip
    evals[0] = max(evals[0], 0.0)
    return Basis(evals, np.ascontiguousarray(evecs), mass)


def compute_basis(
    mesh: Mesh,
    k: int = 100,
    *,
    laplacian: str = "cotan",
    cache: bool | str | Path = True,
) -> Basis:
    """First ``k`` eigenpairs of the Laplace–Beltrami operator of ``mesh``.

    Parameters
    ----------
    mesh : the shape.
    k : number of eigenpairs (up to a few hundred).
    laplacian : ``"cotan"`` (cotangent, default) or ``"robust"`` (intrinsic Delaunay).
    cache : ``True`` for the default cache directory, a path for another, ``False`` for none.

    Returns
    -------
    Basis
        ``evals (k,)``, ``evecs (n_vertices, k)``, ``mass (n_vertices,)``.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if cache is False:
        return _solve(mesh, k, laplacian)
    cache_dir = default_cache_dir() if cache is True else Path(cache)
    path = _cache_path(cache_dir, mesh, k, laplacian)
    if path.is_file():
        try:
            with np.load(path) as z:
                basis = Basis(z["evals"], z["evecs"], z["mass"])
            if basis.n_vertices == mesh.n_vertices and basis.k == k:
                return basis
        except (OSError, ValueError, KeyError):
            pass  # unreadable entry: recompute and overwrite
    basis = _solve(mesh, k, laplacian)
    cache_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(
        path, lambda fh: np.savez(fh, evals=basis.evals, evecs=basis.evecs, mass=basis.mass)
    )
    return basis

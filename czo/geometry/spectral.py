"""Laplace–Beltrami eigenbases, with an on-disk cache.

:func:`compute_basis` solves ``L phi = lambda M phi`` for the first ``k`` eigenpairs by
shift-invert Lanczos (ARPACK through :func:`scipy.sparse.linalg.eigsh` with a small
negative shift and a fixed start vector, so runs are reproducible).  Eigenvalues are
sorted ascending and eigenvectors are M-orthonormal: ``evecs.T @ (mass[:, None] * evecs) = I``.

Meshes with several connected components (scans with small loose pieces): every component
has its own constant eigenfunction and its own modes, which no sample of a small piece may
see, so the basis is computed on the **largest component** (by area) alone and each vertex
of the other components takes the row of its nearest vertex (Euclidean) on it, with mass 0.
Every map then sends a loose piece where the nearby part of the main surface goes.  A
``UserWarning`` names the shape and what was left out.

The cache directory is ``$CZO_CACHE`` (default ``~/.cache/czo``); entries are keyed by a
hash of the mesh arrays, ``k`` and the Laplacian kind, and written atomically.  A cache is
an optimisation only: an entry that cannot be read, holds non-finite values or arrays of
the wrong shape, was written for another mesh, ``k`` or Laplacian, or fails its checksum is
reported by a warning, recomputed and replaced; a cache folder that cannot be written is
reported once and the run goes on without it.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree

from czo.errors import MeshError
from czo.geometry.laplacian import laplacian_and_mass
from czo.geometry.mesh import Mesh, check_mesh, face_areas, mesh_hash, vertex_components
from czo.io.atomic import atomic_write, unwritable_reason

__all__ = ["Basis", "compute_basis", "basis_in_cache", "default_cache_dir", "CACHE_VERSION"]

CACHE_VERSION = 2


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
    """``$CZO_CACHE`` when set and not empty, else ``~/.cache/czo``."""
    return Path(os.environ.get("CZO_CACHE") or Path.home() / ".cache" / "czo")


def _solve(mesh: Mesh, k: int, kind: str, name: str) -> Basis:
    n = mesh.n_vertices
    if k >= n - 1:
        raise MeshError(f"{name}: k={k} eigenpairs need more than {k + 1} vertices, it has {n}")
    L, M = laplacian_and_mass(mesh.vertices, mesh.faces, kind)
    mass = M.diagonal().astype(np.float64)
    if not np.all(mass > 0):
        raise MeshError(f"{name}: {int((mass <= 0).sum())} vertices have zero mass")
    # The shift scales with the spectrum so it stays "small" for any mesh scale.
    sigma = -1e-3 * float(L.diagonal().mean() / mass.mean())
    v0 = np.random.default_rng(0).standard_normal(n)
    try:
        evals, evecs = sla.eigsh(L.tocsc(), k=k, M=M.tocsc(), sigma=sigma, which="LM", v0=v0)
    except (sla.ArpackError, sla.ArpackNoConvergence, RuntimeError) as exc:
        # A singular shifted operator or a stalled Lanczos run: name the mesh, not ARPACK.
        hint = " (try the robust Laplacian)" if kind == "cotan" else ""
        raise MeshError(
            f"{name}: the eigensolver failed on its {kind} Laplacian{hint}: {exc}"
        ) from exc
    if not (np.isfinite(evals).all() and np.isfinite(evecs).all()):
        raise MeshError(f"{name}: the eigensolver returned non-finite values ({kind} Laplacian)")
    order = np.argsort(evals)
    evals, evecs = evals[order], evecs[:, order]
    # The mesh is connected (its largest component), so only lambda_0 is 0, up to round-off;
    # a second eigenvalue <= 0 means the weights lost their precision (cotangents of
    # slivers) and the basis is not one.
    if k > 1 and not evals[1] > 0:
        hint = "; try the robust Laplacian" if kind == "cotan" else ""
        raise MeshError(
            f"{name}: the second eigenvalue of its {kind} Laplacian is {evals[1]:.3g}, not "
            f"positive as on any connected surface: triangles too thin for its weights{hint}"
        )
    # Fix the sign of each eigenvector so results do not depend on ARPACK internals.
    flip = np.sign(evecs[np.argmax(np.abs(evecs), axis=0), np.arange(k)])
    evecs = evecs * flip
    evals[0] = max(evals[0], 0.0)
    return Basis(evals, np.ascontiguousarray(evecs), mass)


def _main_component(mesh: Mesh, name: str) -> np.ndarray | None:
    """Vertices of the largest component (by area), or ``None`` for a connected mesh.

    Warns when there are several components, naming the shape and what is left out.
    """
    labels = vertex_components(mesh)
    n_comp = int(labels.max()) + 1
    if n_comp == 1:
        return None
    areas = np.bincount(
        labels[mesh.faces[:, 0]], weights=face_areas(mesh.vertices, mesh.faces), minlength=n_comp
    )
    keep = np.flatnonzero(labels == int(np.argmax(areas)))
    rest = 100 * (1 - float(areas.max() / areas.sum()))
    warnings.warn(
        f"{name}: {n_comp} connected components; the eigenbasis is computed on the largest "
        f"({keep.size} of {mesh.n_vertices} vertices) and the other "
        f"{mesh.n_vertices - keep.size} vertices ({rest:.2g} % of the area) follow their "
        "nearest vertex on it",
        UserWarning,
        stacklevel=3,
    )
    return keep


def _solve_mesh(mesh: Mesh, k: int, kind: str, keep: np.ndarray | None, name: str) -> Basis:
    """:func:`_solve` on the whole mesh, or on the vertices ``keep`` extended to the rest."""
    if keep is None:
        return _solve(mesh, k, kind, name)
    n = mesh.n_vertices
    remap = np.full(n, -1, dtype=np.int64)
    remap[keep] = np.arange(keep.size)
    sub_faces = remap[mesh.faces[np.isin(mesh.faces[:, 0], keep)]]
    main = _solve(Mesh(mesh.vertices[keep], sub_faces), k, kind, f"{name} (largest component)")
    rest = np.setdiff1d(np.arange(n), keep)
    nearest = cKDTree(mesh.vertices[keep]).query(mesh.vertices[rest])[1]
    evecs = np.empty((n, k))
    evecs[keep] = main.evecs
    evecs[rest] = main.evecs[nearest]
    mass = np.zeros(n)
    mass[keep] = main.mass
    return Basis(main.evals, evecs, mass)


def _digest(evals: np.ndarray, evecs: np.ndarray, mass: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in (evals, evecs, mass):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def _read_entry(path: Path, header: dict, n: int, k: int) -> tuple[Basis | None, str]:
    """The cached basis, or ``(None, why it cannot be used)``."""
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            arrays = {key: z[key] for key in ("evals", "evecs", "mass", "header")}
    except Exception as exc:  # a cache entry may be damaged in any way: never fatal
        return None, f"unreadable ({type(exc).__name__}: {exc})"
    try:
        stored = json.loads(str(arrays["header"][()]))
    except ValueError:
        stored = None
    if not isinstance(stored, dict):
        return None, "unreadable (bad header)"
    if stored != {**header, "digest": stored.get("digest")}:
        return None, "written for another mesh, k or Laplacian"
    evals, evecs, mass = arrays["evals"], arrays["evecs"], arrays["mass"]
    if evals.shape != (k,) or evecs.shape != (n, k) or mass.shape != (n,):
        return None, (
            f"of the wrong shape (evals {evals.shape}, evecs {evecs.shape}, mass {mass.shape})"
        )
    if any(a.dtype != np.float64 for a in (evals, evecs, mass)):
        return None, "not float64"
    if not all(np.isfinite(a).all() for a in (evals, evecs, mass)):
        return None, "holding non-finite values"
    if _digest(evals, evecs, mass) != stored["digest"]:
        return None, "corrupt (checksum mismatch)"
    return Basis(evals, evecs, mass), ""


def _write_entry(path: Path, header: dict, basis: Basis) -> None:
    """Store ``basis`` at ``path``; an unwritable cache is a warning, never an error."""
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        reason = unwritable_reason(folder)
        if reason is None:
            head = {**header, "digest": _digest(basis.evals, basis.evecs, basis.mass)}
            atomic_write(
                path,
                lambda fh: np.savez(
                    fh,
                    evals=basis.evals,
                    evecs=basis.evecs,
                    mass=basis.mass,
                    header=np.array(json.dumps(head, sort_keys=True)),
                ),
            )
            return
    except OSError as exc:
        reason = f"cannot be written ({exc.strerror or exc})"
    warnings.warn(
        f"eigenbasis cache {folder} {reason}: running without a cache",
        UserWarning,
        stacklevel=3,
    )


def _cache_entry(mesh: Mesh, k: int, laplacian: str, cache: bool | str | os.PathLike):
    """Path and header of the cache entry of ``mesh``'s basis (``cache`` not ``False``)."""
    cache_dir = default_cache_dir() if cache is True else Path(cache)
    full_hash = mesh_hash(mesh.vertices, mesh.faces)
    path = cache_dir / f"basis-v{CACHE_VERSION}-{laplacian}-k{k}-{full_hash[:32]}.npz"
    header = {"version": CACHE_VERSION, "kind": laplacian, "k": k, "mesh_hash": full_hash}
    return path, header


def basis_in_cache(
    mesh: Mesh, k: int, *, laplacian: str = "cotan", cache: bool | str | os.PathLike = True
) -> bool:
    """Whether :func:`compute_basis` would find an entry for ``mesh`` in the cache (its
    file exists; it is checked when read)."""
    return cache is not False and _cache_entry(mesh, int(k), laplacian, cache)[0].is_file()


def compute_basis(
    mesh: Mesh,
    k: int = 100,
    *,
    laplacian: str = "cotan",
    cache: bool | str | os.PathLike = True,
) -> Basis:
    """First ``k`` eigenpairs of the Laplace–Beltrami operator of ``mesh``.

    Parameters
    ----------
    mesh : the shape; with several connected components, the basis is that of the largest
        one, extended to the other vertices by nearest neighbours (module docstring).
    k : number of eigenpairs (up to a few hundred).
    laplacian : ``"cotan"`` (cotangent, default) or ``"robust"`` (intrinsic Delaunay).
    cache : ``True`` for the default cache directory, a path for another, ``False`` for none.

    Returns
    -------
    Basis
        ``evals (k,)``, ``evecs (n_vertices, k)``, ``mass (n_vertices,)``.

    Raises
    ------
    MeshError
        A mesh too small for ``k``, arrays that are no mesh
        (:func:`czo.geometry.mesh.check_mesh`), or an eigensolver failure; names the mesh.
    """
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k must be an integer >= 1, got {k!r}")
    k = int(k)
    if laplacian not in ("cotan", "robust"):
        raise ValueError(f"unknown Laplacian kind {laplacian!r}; use 'cotan' or 'robust'")
    name = mesh.name or "mesh"
    mesh = check_mesh(mesh, name)
    keep = _main_component(mesh, name)
    if cache is False:
        return _solve_mesh(mesh, k, laplacian, keep, name)
    path, header = _cache_entry(mesh, k, laplacian, cache)
    if path.is_file():
        basis, why = _read_entry(path, header, mesh.n_vertices, k)
        if basis is not None:
            return basis
        warnings.warn(
            f"eigenbasis cache entry {path} is {why}: recomputing and replacing it",
            UserWarning,
            stacklevel=2,
        )
    basis = _solve_mesh(mesh, k, laplacian, keep, name)
    _write_entry(path, header, basis)
    return basis

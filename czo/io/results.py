"""One self-describing result file per synchronised collection (``.npz``).

:func:`save_result` writes any :class:`~czo.maps.result.MapResult` (a
:class:`~czo.sync.result.CZOResult`: per-shape embeddings ``Psi_i`` and CCLB ``Y_i``, from
which the map between any two shapes follows; an :class:`~czo.maps.result.EdgeMapsResult`:
dense refined maps on the network's edges, e.g. ZoomOut) through its ``to_arrays``, together
with a :class:`ResultMeta`: where the meshes came from, their hashes, the input edges and
free-form settings.  :func:`load_result` reads it back with the ``from_arrays`` of the class
registered for the file's ``kind``.  Every key, dtype and shape is documented in
``docs/results.md``.

The file is written atomically (a temporary file in the destination folder, then
``os.replace``), so an interrupted run never leaves a half-written file under the final name.
Embeddings are stored as float32, which leaves the dense maps unchanged (docs/benchmarks.md,
"Design measurements").
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from czo.errors import ResultError
from czo.evaluation.quality import QualityReport
from czo.geometry.mesh import Mesh, mesh_hash
from czo.io.atomic import atomic_write
from czo.maps.result import EdgeMapsResult, InputMaps, MapResult
from czo.sync.result import CZOResult

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "ResultError",
    "ResultMeta",
    "file_sha256",
    "save_result",
    "read_result",
    "load_result",
]

FORMAT_NAME = "czo-result"
FORMAT_VERSION = 2  # docs/results.md, "Versions": what changed and how old files read

# The class that reads each kind of file.
_KINDS: dict[str, type[MapResult]] = {
    cls.kind: cls for cls in (CZOResult, EdgeMapsResult, InputMaps)
}


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, as hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass(eq=False)
class ResultMeta:
    """What a result file records besides the maps themselves.

    Attributes
    ----------
    names : shape names, in result order.
    n_vertices : ``(n,)`` int64 vertex counts.
    mesh_hashes : per shape :func:`czo.geometry.mesh.mesh_hash` of the area-normalised mesh used.
    file_hashes : per shape :func:`file_sha256` of its mesh file (``""`` if none).
    source_paths : per shape absolute path of its mesh file (``""`` if none).
    edges : ``(E, 2)`` int64 input edges; row ``(i, j)`` means the network held an initial
        map ``T_ij : S_i -> S_j``.
    method : name of the refinement method (``czo.methods.make_method``).
    info : free-form JSON-serialisable settings (schedule, samples, Laplacian, init, ...).
    quality : the ground-truth-free quality of the refined maps on the input edges
        (:class:`czo.evaluation.quality.QualityReport`, the ``quality_*`` keys), or ``None``.
    software_version, format_version, created, kind : filled in by :func:`save_result`
        (``kind``: the file's result kind, ``"embeddings"`` or ``"edge_maps"``).
    """

    names: list[str]
    n_vertices: np.ndarray
    mesh_hashes: list[str]
    file_hashes: list[str]
    source_paths: list[str]
    edges: np.ndarray
    method: str = ""
    info: dict = field(default_factory=dict)
    quality: QualityReport | None = None
    software_version: str = ""
    format_version: int = FORMAT_VERSION
    created: str = ""
    kind: str = ""

    def __post_init__(self) -> None:
        self.names = list(self.names)
        self.n_vertices = np.asarray(self.n_vertices, dtype=np.int64).reshape(-1)
        self.edges = np.asarray(self.edges, dtype=np.int64).reshape(-1, 2)
        n = len(self.names)
        for what, seq in (
            ("n_vertices", self.n_vertices),
            ("mesh_hashes", self.mesh_hashes),
            ("file_hashes", self.file_hashes),
            ("source_paths", self.source_paths),
        ):
            if len(seq) != n:
                raise ValueError(f"ResultMeta: {len(seq)} {what} for {n} shapes")

    @classmethod
    def from_meshes(
        cls,
        meshes: list[Mesh],
        paths: list[str | os.PathLike | None],
        edges,
        *,
        method: str = "",
        info: dict | None = None,
        quality: QualityReport | None = None,
    ) -> ResultMeta:
        """Metadata for area-normalised ``meshes`` loaded from ``paths`` (``None``: no file)."""
        return cls(
            names=[m.name for m in meshes],
            n_vertices=[m.n_vertices for m in meshes],
            mesh_hashes=[mesh_hash(m.vertices, m.faces) for m in meshes],
            file_hashes=[file_sha256(p) if p else "" for p in paths],
            source_paths=[str(Path(p).resolve()) if p else "" for p in paths],
            edges=edges,
            method=method,
            info=dict(info or {}),
            quality=quality,
        )

    def appended(self, mesh: Mesh, path: str | os.PathLike | None, edges) -> ResultMeta:
        """A copy with one more shape (last) and extra input edges ``(E', 2)``."""
        return ResultMeta(
            names=[*self.names, mesh.name],
            n_vertices=np.append(self.n_vertices, mesh.n_vertices),
            mesh_hashes=[*self.mesh_hashes, mesh_hash(mesh.vertices, mesh.faces)],
            file_hashes=[*self.file_hashes, file_sha256(path) if path else ""],
            source_paths=[*self.source_paths, str(Path(path).resolve()) if path else ""],
            edges=np.vstack([self.edges, np.asarray(edges, dtype=np.int64).reshape(-1, 2)]),
            method=self.method,
            info=dict(self.info),
            quality=None if self.quality is None else self.quality.with_shape_added(),
        )


def _str(value: str) -> np.ndarray:
    return np.array(str(value))


def _strings(values: list[str]) -> np.ndarray:
    # A fixed-width unicode array (never object dtype) so loading needs no pickle.
    return np.array([str(v) for v in values], dtype=str).reshape(len(values))


def save_result(result: MapResult, path: str | os.PathLike, meta: ResultMeta) -> Path:
    """Write ``result`` and ``meta`` to ``path`` (``.npz``) atomically.

    Parameters
    ----------
    result : any :class:`~czo.maps.result.MapResult` (a :class:`CZOResult`: embeddings
        ``Psi_i (n_i, m)``, CCLB ``Y_i (k, m)``; an :class:`EdgeMapsResult`: dense
        ``p2p_ij (n_i,)`` on its edges).
    path : destination; its folder must exist.  Written through a temporary file in the
        same folder and ``os.replace``, so no partial file ever has this name.
    meta : the shapes' provenance and the settings (:class:`ResultMeta`); its names and
        vertex counts must be the result's.

    Returns
    -------
    The path written.
    """
    from czo import __version__

    path = Path(path)
    if list(result.names) != meta.names:
        raise ValueError("result and meta name different shapes")
    if tuple(result.n_vertices) != tuple(int(n) for n in meta.n_vertices):
        raise ValueError(
            f"result has {tuple(result.n_vertices)} vertices per shape, meta says "
            f"{tuple(int(n) for n in meta.n_vertices)}"
        )
    if not path.parent.is_dir():
        raise FileNotFoundError(f"output folder does not exist: {path.parent}")
    arrays = {
        "format": _str(FORMAT_NAME),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "software_version": _str(__version__),
        "created": _str(datetime.now(UTC).isoformat(timespec="seconds")),
        "method": _str(meta.method),
        "kind": _str(result.kind),
        "names": _strings(meta.names),
        "n_vertices": meta.n_vertices,
        "mesh_hashes": _strings(meta.mesh_hashes),
        "file_hashes": _strings(meta.file_hashes),
        "source_paths": _strings(meta.source_paths),
        "edges": meta.edges,
        "params": _str(json.dumps(result.params, sort_keys=True)),
        "info": _str(json.dumps(meta.info, sort_keys=True)),
        **result.to_arrays(),
        **(meta.quality.to_arrays() if meta.quality is not None else {}),
    }
    return atomic_write(path, lambda fh: np.savez(fh, **arrays))


class _Archive(Mapping[str, np.ndarray]):
    """The arrays of an open ``.npz``; a missing key raises :class:`ResultError`."""

    def __init__(self, z) -> None:
        self._z = z

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._z.files:
            raise ResultError(f"corrupt result file: key {key!r} is missing")
        return self._z[key]

    def __contains__(self, key: object) -> bool:
        return key in self._z.files

    def __iter__(self):
        return iter(self._z.files)

    def __len__(self) -> int:
        return len(self._z.files)


def read_result(path: str | os.PathLike) -> tuple[MapResult, ResultMeta]:
    """Read a result file written by :func:`save_result`.

    Returns
    -------
    result : :class:`CZOResult` (embeddings as float64) or :class:`EdgeMapsResult`, as the
        file's ``kind`` says.
    meta : :class:`ResultMeta`.

    Raises
    ------
    FileNotFoundError
        No such file.
    ResultError
        Not a czo result file, a corrupt one, or one written in a newer format version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"result file not found: {path}")
    with open(path, "rb") as fh:
        if fh.read(4) != b"PK\x03\x04":
            raise ResultError(f"{path}: not a czo result file (not an .npz archive)")
        fh.seek(0)
        try:
            with np.load(fh, allow_pickle=False) as z:
                return _read(_Archive(z), path)
        except ResultError as exc:
            raise ResultError(f"{path}: {exc}") from None
        except (ValueError, KeyError, IndexError, zipfile.BadZipFile, OSError) as exc:
            raise ResultError(f"{path}: not a readable czo result file ({exc})") from None


def _text(z: _Archive, key: str) -> str:
    return str(z[key][()])


def _quality(z: _Archive, n_shapes: int) -> QualityReport | None:
    """The ``quality_*`` keys as a report (``None`` when the file has none)."""
    if "quality_edges" not in z:
        return None
    report = QualityReport.from_arrays(z)
    n_edges = len(report.edges)
    sizes = {
        len(report.reversal),
        len(report.discrepancy),
        len(report.distortion),
        len(report.score),
    }
    if sizes != {n_edges} or len(report.shape_score) != n_shapes:
        raise ResultError("corrupt result file: quality_* arrays of different lengths")
    if n_edges and (report.edges.min() < 0 or report.edges.max() >= n_shapes):
        raise ResultError("corrupt result file: quality_edges name shapes that do not exist")
    return report


def _read(z: _Archive, path: Path) -> tuple[MapResult, ResultMeta]:
    if "format" not in z or _text(z, "format") != FORMAT_NAME:
        raise ResultError(f"not a czo result file (no {FORMAT_NAME!r} format marker)")
    version = int(z["format_version"])
    if version > FORMAT_VERSION:
        raise ResultError(
            f"written in result format version {version} by czo "
            f"{_text(z, 'software_version')}; this czo reads up to version "
            f"{FORMAT_VERSION}: upgrade czo"
        )
    kind = _text(z, "kind")
    cls = _KINDS.get(kind)
    if cls is None:
        raise ResultError(f"unknown result kind {kind!r} (expected one of {list(_KINDS)})")
    meta = ResultMeta(
        names=[str(s) for s in z["names"]],
        n_vertices=z["n_vertices"],
        mesh_hashes=[str(s) for s in z["mesh_hashes"]],
        file_hashes=[str(s) for s in z["file_hashes"]],
        source_paths=[str(s) for s in z["source_paths"]],
        edges=z["edges"],
        method=_text(z, "method"),
        info=json.loads(_text(z, "info")),
        software_version=_text(z, "software_version"),
        format_version=version,
        created=_text(z, "created"),
        kind=kind,
        quality=_quality(z, len(z["names"])),
    )
    result = cls.from_arrays(
        z,
        names=list(meta.names),
        n_vertices=meta.n_vertices,
        params=json.loads(_text(z, "params")),
        format_version=version,
    )
    return result, meta


def load_result(path: str | os.PathLike) -> MapResult:
    """The result stored in ``path`` (:func:`read_result` without the metadata)."""
    return read_result(path)[0]

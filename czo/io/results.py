"""One self-describing result file per synchronised collection (``.npz``).

:func:`save_result` writes a :class:`~czo.sync.consistent.CZOResult` (per-shape embeddings
``Psi_i`` and CCLB ``Y_i``, from which the map between any two shapes follows) or an
:class:`~czo.baselines.EdgeMapsResult` (dense refined maps on the network's edges, e.g.
ZoomOut), together with a :class:`ResultMeta`: where the meshes came from, their hashes, the
input edges and free-form settings.  :func:`load_result` reads it back.  Every key, dtype and
shape is documented in ``docs/results.md``.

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
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from czo.baselines import EdgeMapsResult
from czo.errors import ResultError
from czo.geometry.mesh import Mesh, mesh_hash
from czo.io.atomic import atomic_write
from czo.sync.consistent import CZOResult, IterationRecord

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
FORMAT_VERSION = 2
# Version 1 keyed the CZO weights by the functional edge: its `weight_edges` row (a, b) is
# the point-wise edge (b, a) of version 2.
_FUNCTIONAL_WEIGHT_EDGES = 1

_KINDS = ("embeddings", "edge_maps")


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
    software_version, format_version, created : filled in by :func:`save_result`.
    """

    names: list[str]
    n_vertices: np.ndarray
    mesh_hashes: list[str]
    file_hashes: list[str]
    source_paths: list[str]
    edges: np.ndarray
    method: str = ""
    info: dict = field(default_factory=dict)
    software_version: str = ""
    format_version: int = FORMAT_VERSION
    created: str = ""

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
        )


def _str(value: str) -> np.ndarray:
    return np.array(str(value))


def _strings(values: list[str]) -> np.ndarray:
    # A fixed-width unicode array (never object dtype) so loading needs no pickle.
    return np.array([str(v) for v in values], dtype=str).reshape(len(values))


def _history_arrays(history: list[IterationRecord]) -> dict[str, np.ndarray]:
    stages: list[str] = []
    wedges: list[tuple[int, int]] = []
    for rec in history:
        stages += [s for s in rec.seconds if s not in stages]
        wedges += [e for e in rec.weights if e not in set(wedges)]
    wedges.sort()
    seconds = np.full((len(history), len(stages)), np.nan)
    weights = np.full((len(history), len(wedges)), np.nan)
    col = {e: c for c, e in enumerate(wedges)}
    for t, rec in enumerate(history):
        for c, s in enumerate(stages):
            if s in rec.seconds:
                seconds[t, c] = rec.seconds[s]
        for e, w in rec.weights.items():
            weights[t, col[e]] = w
    return {
        "history_k": np.array([rec.k for rec in history], dtype=np.int64),
        "history_stages": _strings(stages),
        "history_seconds": seconds,
        "weight_edges": np.array(wedges, dtype=np.int64).reshape(-1, 2),
        "history_weights": weights,
    }


def _result_arrays(result: CZOResult | EdgeMapsResult, meta: ResultMeta) -> dict[str, np.ndarray]:
    if isinstance(result, CZOResult):
        for t, (e, n) in enumerate(zip(result.embeddings, meta.n_vertices, strict=True)):
            if e.shape[0] != n:
                raise ValueError(
                    f"embedding of {result.names[t]} has {e.shape[0]} rows, meta says {n} vertices"
                )
        offsets = np.concatenate([[0], np.cumsum(meta.n_vertices)]).astype(np.int64)
        return {
            "kind": _str("embeddings"),
            "vertex_offsets": offsets,
            "embeddings": np.vstack(result.embeddings).astype(np.float32),
            "cclb": np.stack(result.cclb).astype(np.float64),
            **_history_arrays(result.history),
        }
    if isinstance(result, EdgeMapsResult):
        map_edges = sorted(result.maps)
        lengths = [result.maps[e].shape[0] for e in map_edges]
        for (i, j), n in zip(map_edges, lengths, strict=True):
            if n != meta.n_vertices[i]:
                raise ValueError(
                    f"map {result.names[i]} -> {result.names[j]} has {n} entries, "
                    f"meta says {meta.n_vertices[i]} vertices"
                )
        stages = list(result.seconds)
        return {
            "kind": _str("edge_maps"),
            "map_edges": np.array(map_edges, dtype=np.int64).reshape(-1, 2),
            "map_offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            "maps": np.concatenate([result.maps[e] for e in map_edges]).astype(np.int64),
            "seconds_stages": _strings(stages),
            "seconds": np.array([result.seconds[s] for s in stages], dtype=np.float64),
        }
    raise TypeError(f"cannot save a {type(result).__name__}: expected CZOResult or EdgeMapsResult")


def save_result(
    result: CZOResult | EdgeMapsResult, path: str | os.PathLike, meta: ResultMeta
) -> Path:
    """Write ``result`` and ``meta`` to ``path`` (``.npz``) atomically.

    Parameters
    ----------
    result : a :class:`CZOResult` (embeddings ``Psi_i (n_i, m)``, CCLB ``Y_i (k, m)``) or an
        :class:`EdgeMapsResult` (dense ``p2p_ij (n_i,)`` on its edges).
    path : destination; its folder must exist.  Written through a temporary file in the
        same folder and ``os.replace``, so no partial file ever has this name.
    meta : the shapes' provenance and the settings (:class:`ResultMeta`); its names must be
        the result's.

    Returns
    -------
    The path written.
    """
    from czo import __version__

    path = Path(path)
    if list(result.names) != meta.names:
        raise ValueError("result and meta name different shapes")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"output folder does not exist: {path.parent}")
    arrays = {
        "format": _str(FORMAT_NAME),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "software_version": _str(__version__),
        "created": _str(datetime.now(UTC).isoformat(timespec="seconds")),
        "method": _str(meta.method),
        "names": _strings(meta.names),
        "n_vertices": meta.n_vertices,
        "mesh_hashes": _strings(meta.mesh_hashes),
        "file_hashes": _strings(meta.file_hashes),
        "source_paths": _strings(meta.source_paths),
        "edges": meta.edges,
        "params": _str(json.dumps(result.params, sort_keys=True)),
        "info": _str(json.dumps(meta.info, sort_keys=True)),
        **_result_arrays(result, meta),
    }
    return atomic_write(path, lambda fh: np.savez(fh, **arrays))


def _get(z, key: str, path: Path) -> np.ndarray:
    if key not in z.files:
        raise ResultError(f"{path}: corrupt result file: key {key!r} is missing")
    return z[key]


def _text(z, key: str, path: Path) -> str:
    return str(_get(z, key, path)[()])


def _history(z, path: Path, version: int) -> list[IterationRecord]:
    ks = _get(z, "history_k", path)
    stages = [str(s) for s in _get(z, "history_stages", path)]
    seconds = _get(z, "history_seconds", path)
    rows = _get(z, "weight_edges", path).reshape(-1, 2)
    if version <= _FUNCTIONAL_WEIGHT_EDGES:
        rows = rows[:, ::-1]
    wedges = [(int(a), int(b)) for a, b in rows]
    weights = _get(z, "history_weights", path)
    out = []
    for t, k in enumerate(ks):
        secs = {s: float(seconds[t, c]) for c, s in enumerate(stages) if np.isfinite(seconds[t, c])}
        w = {e: float(weights[t, c]) for c, e in enumerate(wedges) if np.isfinite(weights[t, c])}
        out.append(IterationRecord(int(k), w, secs))
    return out


def read_result(path: str | os.PathLike) -> tuple[CZOResult | EdgeMapsResult, ResultMeta]:
    """Read a result file written by :func:`save_result`.

    Returns
    -------
    result : :class:`CZOResult` (embeddings as float64) or :class:`EdgeMapsResult`.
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
                return _read(z, path)
        except ResultError:
            raise
        except (ValueError, KeyError, IndexError, zipfile.BadZipFile, OSError) as exc:
            raise ResultError(f"{path}: not a readable czo result file ({exc})") from None


def _read(z, path: Path) -> tuple[CZOResult | EdgeMapsResult, ResultMeta]:
    if "format" not in z.files or str(z["format"][()]) != FORMAT_NAME:
        raise ResultError(f"{path}: not a czo result file (no {FORMAT_NAME!r} format marker)")
    version = int(_get(z, "format_version", path))
    if version > FORMAT_VERSION:
        raise ResultError(
            f"{path}: written in result format version {version} by czo "
            f"{_text(z, 'software_version', path)}; this czo reads up to version "
            f"{FORMAT_VERSION}: upgrade czo"
        )
    meta = ResultMeta(
        names=[str(s) for s in _get(z, "names", path)],
        n_vertices=_get(z, "n_vertices", path),
        mesh_hashes=[str(s) for s in _get(z, "mesh_hashes", path)],
        file_hashes=[str(s) for s in _get(z, "file_hashes", path)],
        source_paths=[str(s) for s in _get(z, "source_paths", path)],
        edges=_get(z, "edges", path),
        method=_text(z, "method", path),
        info=json.loads(_text(z, "info", path)),
        software_version=_text(z, "software_version", path),
        format_version=version,
        created=_text(z, "created", path),
    )
    params = json.loads(_text(z, "params", path))
    kind = _text(z, "kind", path)
    n = meta.n_vertices
    if kind == "embeddings":
        offsets = _get(z, "vertex_offsets", path)
        emb = _get(z, "embeddings", path)
        cclb = _get(z, "cclb", path)
        if not np.array_equal(np.diff(offsets), n) or offsets[-1] != emb.shape[0]:
            raise ResultError(f"{path}: corrupt result file: embedding rows do not match shapes")
        if cclb.shape[0] != len(n) or cclb.shape[2] != emb.shape[1]:
            raise ResultError(f"{path}: corrupt result file: CCLB does not match embeddings")
        embeddings = [emb[offsets[t] : offsets[t + 1]].astype(np.float64) for t in range(len(n))]
        result = CZOResult(
            names=list(meta.names),
            embeddings=embeddings,
            cclb=list(cclb),
            history=_history(z, path, version),
            params=params,
        )
    elif kind == "edge_maps":
        edges = _get(z, "map_edges", path)
        offsets = _get(z, "map_offsets", path)
        flat = _get(z, "maps", path)
        if offsets.shape[0] != edges.shape[0] + 1 or offsets[-1] != flat.shape[0]:
            raise ResultError(f"{path}: corrupt result file: map offsets do not match maps")
        maps = {}
        for t, (i, j) in enumerate(edges):
            m = flat[offsets[t] : offsets[t + 1]]
            if m.shape[0] != n[i] or (m.size and (m.min() < 0 or m.max() >= n[j])):
                raise ResultError(f"{path}: corrupt result file: map {i} -> {j} does not fit")
            maps[(int(i), int(j))] = m
        stages = [str(s) for s in _get(z, "seconds_stages", path)]
        secs = _get(z, "seconds", path)
        result = EdgeMapsResult(
            names=list(meta.names),
            maps=maps,
            seconds={s: float(t) for s, t in zip(stages, secs, strict=True)},
            params=params,
            n_vertices=tuple(int(v) for v in n),
        )
    else:
        raise ResultError(f"{path}: unknown result kind {kind!r} (expected one of {_KINDS})")
    return result, meta


def load_result(path: str | os.PathLike) -> CZOResult | EdgeMapsResult:
    """The result stored in ``path`` (:func:`read_result` without the metadata)."""
    return read_result(path)[0]

"""Shape collections described by a ``dataset.toml`` file.

The vocabulary (every key, its meaning and index bases) is documented in ``docs/datasets.md``.
:func:`load_dataset` reads and checks the description and returns a :class:`Dataset`.

What is checked when:

* at load: the TOML keys and their types, the mesh glob, the collection regex, the presence
  of every ground-truth file, the landmark names / symmetry files, the test pairs (known
  shapes, same collection) and the init-map files (which edges exist);
* on first ground-truth access to a collection (or :meth:`Dataset.validate_ground_truth`):
  the ground-truth files' contents (line counts, id ranges against the meshes' vertex
  counts);
* in :meth:`Dataset.init_map`: the map file's contents against both vertex counts.

Every problem raises :class:`DatasetError` (a ``ValueError``) naming the file; map-file
contents raise :class:`czo.errors.MapError`, which names the file too.
"""

from __future__ import annotations

import glob
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from czo.datasets.tables import (
    TOP_SPEC,
    GroundTruth,
    InitSet,
    check_table,
    collections_table,
    ground_truth_table,
    init_maps_table,
    pairs_table,
)
from czo.errors import DatasetError, InputError, MapError
from czo.geometry.mesh import Mesh
from czo.io.folders import unique_stems
from czo.io.mapfiles import read_landmarks, read_p2p
from czo.io.meshes import MESH_SUFFIXES, load_mesh

__all__ = ["Dataset", "DatasetError", "load_dataset"]


@dataclass(eq=False)
class Dataset:
    """A shape collection described by a ``dataset.toml``.

    Attributes
    ----------
    name : dataset name.
    root : folder holding ``dataset.toml``; every path in it is relative to this.
    shape_names : shape names (mesh file stems), sorted by plain string order (so ``cat10``
        comes before ``cat2``), which is deterministic and the same as ``ls``.
    collections : collection name -> its shapes (in ``shape_names`` order). Correspondences
        exist only within one collection. Without ``[collections]`` there is one collection,
        named after the dataset.
    gt_kind : ``"template"``, ``"landmarks"`` or ``None`` (no ground truth).
    pairs : test pairs ``(source, target)`` from ``[pairs] file``, or ``None``.
    init_map_sets : names of the ``[init_maps.NAME]`` tables, in file order.
    landmark_names : names of the ground-truth points from ``[ground_truth] names``, or
        ``None``; entry ``k`` names line ``k`` of the ground-truth files.
    """

    name: str
    root: Path
    shape_names: list[str]
    collections: dict[str, list[str]]
    gt_kind: str | None
    pairs: list[tuple[str, str]] | None
    init_map_sets: list[str]
    landmark_names: list[str] | None = None
    _mesh_paths: dict[str, Path] = field(default_factory=dict, repr=False)
    _collection_of: dict[str, str] = field(default_factory=dict, repr=False)
    _gt: GroundTruth | None = field(default=None, repr=False)
    _init: dict[str, InitSet] = field(default_factory=dict, repr=False)
    _n_vertices: dict[str, int] = field(default_factory=dict, repr=False)
    # shape -> (direct ids, symmetric-file ids or None); filled a collection at a time.
    _gt_cache: dict[str, tuple[np.ndarray, np.ndarray | None]] = field(
        default_factory=dict, repr=False
    )

    # ---- shapes -------------------------------------------------------------------------

    def _check_shape(self, name: str) -> None:
        if name not in self._mesh_paths:
            raise DatasetError(f"{self.name}: unknown shape {name!r}")

    def mesh_path(self, name: str) -> Path:
        """Path of shape ``name``'s mesh file."""
        self._check_shape(name)
        return self._mesh_paths[name]

    def load_mesh(self, name: str, normalize: bool = True) -> Mesh:
        """Load shape ``name`` with :func:`czo.io.meshes.load_mesh` (unit total area by default).

        The vertex numbering is the file's, so ground truth and map files index it directly.
        """
        mesh = load_mesh(self.mesh_path(name), name=name, normalize=normalize)
        self._n_vertices[name] = mesh.n_vertices
        return mesh

    def n_vertices(self, name: str) -> int:
        """Number of vertices of shape ``name`` (OFF: read from the header only; cached).

        Raises
        ------
        DatasetError, czo.errors.MeshError
            An unreadable OFF header or mesh file, naming the file.
        """
        if name not in self._n_vertices:
            path = self.mesh_path(name)
            if path.suffix.lower() == ".off":
                self._n_vertices[name] = _off_vertex_count(path)
            else:
                self._n_vertices[name] = load_mesh(path, name=name).n_vertices
        return self._n_vertices[name]

    def collection_of(self, name: str) -> str:
        """Name of the collection shape ``name`` belongs to."""
        self._check_shape(name)
        return self._collection_of[name]

    # ---- ground truth -------------------------------------------------------------------

    def _gt_path(self, pattern: str, name: str) -> Path:
        return self.root / pattern.replace("{name}", name)

    def _read_gt(self, pattern: str, name: str) -> np.ndarray:
        gt = self._gt
        assert gt is not None
        try:
            return read_landmarks(
                self._gt_path(pattern, name), base=gt.base, n_vertices=self.n_vertices(name)
            )
        except MapError as exc:
            raise DatasetError(f"ground truth of shape {name!r}: {exc}") from None

    def _load_collection_gt(self, collection: str) -> None:
        gt = self._gt
        assert gt is not None
        members = self.collections[collection]
        direct = {n: self._read_gt(gt.files, n) for n in members}
        sym = (
            {n: self._read_gt(gt.symmetric_files, n) for n in members}
            if gt.symmetric_files
            else None
        )
        # Line k is the same point on every shape, so every file has the same length.
        ref = members[0]
        n_points = direct[ref].shape[0]
        tables = [(gt.files, direct)] + ([(gt.symmetric_files, sym)] if sym is not None else [])
        for pattern, table in tables:
            for n, ids in table.items():
                if ids.shape[0] != n_points:
                    raise DatasetError(
                        f"{self._gt_path(pattern, n)}: {ids.shape[0]} lines, but "
                        f"{self._gt_path(gt.files, ref)} has {n_points}: every ground-truth "
                        f"file of collection {collection!r} must have the same number of lines "
                        "(line k = the same point on every shape)"
                    )
        if self.landmark_names is not None and n_points != len(self.landmark_names):
            raise DatasetError(
                f"{self._gt_path(gt.files, ref)}: {n_points} ground-truth points, but the "
                f"names file lists {len(self.landmark_names)}"
            )
        if gt.mirror_pairs is not None:
            gt.mirror(n_points)
        for n in members:
            # Read-only: callers get the cached arrays themselves.
            direct[n].flags.writeable = False
            if sym is not None:
                sym[n].flags.writeable = False
            self._gt_cache[n] = (direct[n], sym[n] if sym is not None else None)

    def validate_ground_truth(self) -> None:
        """Read and check every ground-truth file now (otherwise done per collection)."""
        if self._gt is None:
            return
        for collection in self.collections:
            if self.collections[collection][0] not in self._gt_cache:
                self._load_collection_gt(collection)

    def gt_ids(self, name: str, symmetric: bool = False) -> np.ndarray:
        """Ground-truth vertex ids of shape ``name``.

        Parameters
        ----------
        name : shape name.
        symmetric : return the ids of the mirrored points: line ``k`` is then the vertex of
            ``name`` that is the mirror image of point ``k`` (from ``symmetric_files``, or
            the direct ids reordered by the landmark ``symmetry`` file).

        Returns
        -------
        ids : ndarray, shape (n_points,), int64
            0-based vertex ids; entry ``k`` is the ``k``-th template point / landmark.
        """
        gt = self._gt
        if gt is None:
            raise DatasetError(f"{self.name}: dataset has no [ground_truth]")
        self._check_shape(name)
        if name not in self._gt_cache:
            self._load_collection_gt(self._collection_of[name])
        direct, sym = self._gt_cache[name]
        if not symmetric:
            return direct
        if sym is not None:
            return sym
        if gt.mirror_pairs is not None:
            return direct[gt.mirror(direct.shape[0])]
        raise DatasetError(
            f"{self.name}: no symmetric ground truth (give symmetric_files or symmetry)"
        )

    @property
    def has_symmetric_gt(self) -> bool:
        """Whether mirrored ground truth exists (``symmetric_files`` or ``symmetry``)."""
        gt = self._gt
        return gt is not None and (gt.symmetric_files is not None or gt.mirror_pairs is not None)

    def gt_correspondence(
        self, a: str, b: str, symmetric: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth correspondences between shapes ``a`` and ``b``.

        Returns
        -------
        ids_a, ids_b : ndarray, shape (n_points,), int64
            Vertex ``ids_a[k]`` of ``a`` corresponds to vertex ``ids_b[k]`` of ``b``. With
            ``symmetric=True``, ``ids_b`` is the mirrored ground truth on ``b``
            (``gt_ids(b, symmetric=True)``), for symmetry-aware evaluation.
        """
        ca, cb = self.collection_of(a), self.collection_of(b)
        if ca != cb:
            raise DatasetError(
                f"{self.name}: {a!r} (collection {ca!r}) and {b!r} (collection {cb!r}) are in "
                "different collections: there is no ground truth between them"
            )
        return self.gt_ids(a), self.gt_ids(b, symmetric=symmetric)

    # ---- initial maps -------------------------------------------------------------------

    def _init_set(self, set_name: str) -> InitSet:
        if set_name not in self._init:
            raise DatasetError(
                f"{self.name}: unknown init-map set {set_name!r} (have {self.init_map_sets})"
            )
        return self._init[set_name]

    def init_edges(self, set_name: str) -> list[tuple[str, str]]:
        """Edges ``(source, target)`` of init-map set ``set_name`` whose files exist, sorted."""
        return list(self._init_set(set_name).edges)

    def init_map_path(self, set_name: str, source: str, target: str) -> Path:
        """Path of the map file ``source -> target`` of set ``set_name``."""
        pattern = self._init_set(set_name).files
        self._check_shape(source)
        self._check_shape(target)
        return self.root / pattern.replace("{source}", source).replace("{target}", target)

    def init_map(self, set_name: str, source: str, target: str) -> np.ndarray:
        """Initial map ``T : source -> target`` from set ``set_name``.

        Returns
        -------
        p2p : ndarray, shape (n_source,), int64
            0-based: vertex ``p`` of ``source`` maps to vertex ``p2p[p]`` of ``target``.

        Raises
        ------
        FileNotFoundError, czo.errors.MapError
            Both name the file.
        """
        path = self.init_map_path(set_name, source, target)
        return read_p2p(
            path,
            base=self._init_set(set_name).base,
            n_source=self.n_vertices(source),
            n_target=self.n_vertices(target),
        )


# ---- loading ----------------------------------------------------------------------------


def _off_vertex_count(path: Path) -> int:
    """Vertex count from an OFF header (counts on the ``OFF`` line or the next one)."""
    with open(path, encoding="utf-8", errors="replace") as fh:
        lines = []
        for line in fh:
            line = line.split("#", 1)[0].strip()
            if line:
                lines.append(line)
                if len(lines) == 2:
                    break
    head = lines[0].split() if lines else []
    if not head or not head[0].upper().endswith("OFF"):
        raise DatasetError(f"{path}: not an OFF file")
    counts = head[1:] if len(head) > 1 else (lines[1].split() if len(lines) > 1 else [])
    try:
        return int(counts[0])
    except (ValueError, IndexError):
        raise DatasetError(f"{path}: cannot read the vertex count from the OFF header") from None


def _find_meshes(root: Path, pattern: str, where: str) -> dict[str, Path]:
    matches = sorted(
        p for p in glob.glob(pattern, root_dir=root, recursive=True) if (root / p).is_file()
    )
    if not matches:
        raise DatasetError(f"{where}: meshes = {pattern!r} matches no file under {root}")
    paths = [root / rel for rel in matches]
    for path in paths:
        if path.suffix.lower() not in MESH_SUFFIXES:
            raise DatasetError(
                f"{where}: {path} matched by meshes = {pattern!r} is not a mesh "
                f"(suffixes {list(MESH_SUFFIXES)})"
            )
    try:
        return dict(sorted(unique_stems(paths).items()))
    except InputError as exc:
        raise DatasetError(f"{where}: {exc}") from None


def load_dataset(root: str | Path) -> Dataset:
    """Read ``root/dataset.toml`` and check it (see the module docstring for what when).

    Parameters
    ----------
    root : the dataset folder, or the path of its ``dataset.toml``.

    Raises
    ------
    DatasetError
        Naming the file, for a missing or malformed description or a missing file.
    """
    root = Path(root)
    toml_path = root if root.name == "dataset.toml" else root / "dataset.toml"
    root = toml_path.parent
    if not toml_path.is_file():
        raise DatasetError(f"dataset description not found: {toml_path}")
    try:
        spec = tomllib.loads(toml_path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{toml_path}: invalid TOML: {exc}") from None
    where = str(toml_path)
    check_table(spec, TOP_SPEC, where)

    mesh_paths = _find_meshes(root, spec["meshes"], where)
    names = list(mesh_paths)
    collections = collections_table(spec.get("collections"), names, spec["name"], where)
    collection_of = {n: c for c, members in collections.items() for n in members}
    gt, landmark_names = ground_truth_table(spec.get("ground_truth"), root, names, where)
    pairs = pairs_table(spec.get("pairs"), root, collection_of, where)
    init = {
        set_name: init_maps_table(set_name, set_spec, root, collection_of, where)
        for set_name, set_spec in spec.get("init_maps", {}).items()
    }
    return Dataset(
        name=spec["name"],
        root=root,
        shape_names=names,
        collections=collections,
        gt_kind=gt.kind if gt is not None else None,
        pairs=pairs,
        init_map_sets=list(init),
        landmark_names=landmark_names,
        _mesh_paths=mesh_paths,
        _collection_of=collection_of,
        _gt=gt,
        _init=init,
    )

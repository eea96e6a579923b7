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
import re
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from czo.errors import DatasetError, MapError
from czo.geometry.mesh import Mesh
from czo.io.mapfiles import read_landmarks, read_p2p
from czo.io.meshes import MESH_SUFFIXES, load_mesh

__all__ = ["Dataset", "DatasetError", "load_dataset"]

GT_KINDS = ("template", "landmarks")

# key -> (type, required); a table is checked against its spec, unknown keys are errors.
_TOP_SPEC = {
    "name": (str, True),
    "meshes": (str, True),
    "collections": (dict, False),
    "ground_truth": (dict, False),
    "pairs": (dict, False),
    "init_maps": (dict, False),
}
_COLLECTIONS_SPEC = {"regex": (str, True)}
_GT_SPEC = {
    "kind": (str, True),
    "files": (str, True),
    "base": (int, True),
    "symmetric_files": (str, False),
    "names": (str, False),
    "symmetry": (str, False),
}
_PAIRS_SPEC = {"file": (str, True)}
_INIT_SPEC = {"files": (str, True), "base": (int, True)}

_PLACEHOLDER = re.compile(r"\{[^{}]*\}")


@dataclass(frozen=True)
class _GroundTruth:
    kind: str
    files: str
    base: int
    symmetric_files: str | None
    # Left/right pairs of point indices (0-based), shape (n_pairs, 2), from `symmetry`.
    mirror_pairs: np.ndarray | None
    symmetry_path: Path | None

    def mirror(self, n_points: int) -> np.ndarray:
        """Point index -> index of its mirror image, shape (n_points,)."""
        assert self.mirror_pairs is not None
        if self.mirror_pairs.size and int(self.mirror_pairs.max()) >= n_points:
            raise DatasetError(
                f"{self.symmetry_path}: landmark index {int(self.mirror_pairs.max())} out of "
                f"range for {n_points} ground-truth points (numbered from 0 here)"
            )
        perm = np.arange(n_points, dtype=np.int64)
        perm[self.mirror_pairs[:, 0]] = self.mirror_pairs[:, 1]
        perm[self.mirror_pairs[:, 1]] = self.mirror_pairs[:, 0]
        return perm


@dataclass(frozen=True)
class _InitSet:
    files: str
    base: int
    edges: list[tuple[str, str]]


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
    _gt: _GroundTruth | None = field(default=None, repr=False)
    _init: dict[str, _InitSet] = field(default_factory=dict, repr=False)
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
        """Number of vertices of shape ``name`` (OFF: read from the header only; cached)."""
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

    def _init_set(self, set_name: str) -> _InitSet:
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


def _check_table(table: dict, spec: dict, where: str) -> None:
    unknown = sorted(set(table) - set(spec))
    if unknown:
        raise DatasetError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(spec)}")
    for key, (kind, required) in spec.items():
        if key not in table:
            if required:
                raise DatasetError(f"{where}: missing required key {key!r}")
            continue
        value = table[key]
        # bool is an int subclass; `base = true` is a mistake, not a base.
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise DatasetError(
                f"{where}: key {key!r} must be a {'table' if kind is dict else kind.__name__}, "
                f"got {value!r}"
            )


def _check_placeholders(pattern: str, allowed: set[str], where: str) -> None:
    for ph in _PLACEHOLDER.findall(pattern):
        if ph not in allowed:
            raise DatasetError(
                f"{where}: unknown placeholder {ph} in {pattern!r} (use {sorted(allowed)})"
            )


def _check_base(base: int, where: str) -> None:
    if base not in (0, 1):
        raise DatasetError(f"{where}: base must be 0 or 1, got {base}")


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
    paths: dict[str, Path] = {}
    for rel in matches:
        path = root / rel
        if path.suffix.lower() not in MESH_SUFFIXES:
            raise DatasetError(
                f"{where}: {path} matched by meshes = {pattern!r} is not a mesh "
                f"(suffixes {list(MESH_SUFFIXES)})"
            )
        if path.stem in paths:
            raise DatasetError(
                f"{where}: two meshes named {path.stem!r}: {paths[path.stem]} and {path}"
            )
        paths[path.stem] = path
    return dict(sorted(paths.items()))


def _collections(
    spec: dict | None, names: list[str], dataset_name: str, where: str
) -> dict[str, list[str]]:
    if spec is None:
        return {dataset_name: list(names)}
    _check_table(spec, _COLLECTIONS_SPEC, f"{where} [collections]")
    try:
        regex = re.compile(spec["regex"])
    except re.error as exc:
        raise DatasetError(
            f"{where} [collections]: invalid regex {spec['regex']!r}: {exc}"
        ) from None
    if regex.groups < 1:
        raise DatasetError(
            f"{where} [collections]: regex {spec['regex']!r} needs a group: group 1 names "
            "the collection"
        )
    out: dict[str, list[str]] = {}
    for n in names:
        m = regex.search(n)
        if m is None or not m.group(1):
            raise DatasetError(
                f"{where} [collections]: shape {n!r} does not match regex {spec['regex']!r} "
                "(or group 1 is empty)"
            )
        out.setdefault(m.group(1), []).append(n)
    return dict(sorted(out.items()))


def _read_landmark_names(path: Path) -> tuple[list[str], int]:
    """Parse ``index: name`` lines; returns the names and the first index (0 or 1)."""
    if not path.is_file():
        raise DatasetError(f"landmark names file not found: {path}")
    indices, names = [], []
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        idx, sep, text = line.partition(":")
        try:
            if not sep:
                raise ValueError
            indices.append(int(idx))
        except ValueError:
            raise DatasetError(f"{path}: line {k}: expected 'index: name', got {line!r}") from None
        names.append(text.strip())
    if not indices:
        raise DatasetError(f"{path}: no landmark names")
    first = indices[0]
    if first not in (0, 1) or indices != list(range(first, first + len(indices))):
        raise DatasetError(
            f"{path}: landmark indices must be consecutive from 0 or 1, got {indices[:5]}..."
        )
    return names, first


def _read_symmetry(path: Path, first: int, n_points: int | None) -> np.ndarray:
    """Left/right pairs from a symmetry file (groups of landmark indices, one per line).

    Indices are numbered from ``first`` (as in the names file). A group of two is a
    left/right pair that the mirror swaps; a group of one (or an index that no line lists)
    is its own mirror image. Longer groups (orbits of a rotational symmetry) have no single
    mirror and are rejected.

    Returns
    -------
    pairs : ndarray, shape (n_pairs, 2), int64, 0-based point indices.
    """
    if not path.is_file():
        raise DatasetError(f"landmark symmetry file not found: {path}")
    pairs = []
    seen: set[int] = set()
    last = f"{n_points - 1 + first}" if n_points is not None else "..."
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            group = [int(t) - first for t in line.split()]
        except ValueError:
            raise DatasetError(
                f"{path}: line {k}: expected landmark indices, got {line!r}"
            ) from None
        if len(group) > 2:
            raise DatasetError(
                f"{path}: line {k}: group {line.strip()!r} has more than two members; only "
                "left/right pairs and self-symmetric landmarks are supported"
            )
        for i in group:
            if i < 0 or (n_points is not None and i >= n_points):
                raise DatasetError(
                    f"{path}: line {k}: landmark index {i + first} out of range [{first}, {last}]"
                )
            if i in seen:
                raise DatasetError(f"{path}: line {k}: landmark {i + first} listed twice")
            seen.add(i)
        if len(group) == 2:
            pairs.append(group)
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def _ground_truth(
    spec: dict | None,
    root: Path,
    names: list[str],
    where: str,
) -> tuple[_GroundTruth | None, list[str] | None]:
    if spec is None:
        return None, None
    w = f"{where} [ground_truth]"
    _check_table(spec, _GT_SPEC, w)
    if spec["kind"] not in GT_KINDS:
        raise DatasetError(f"{w}: kind must be one of {list(GT_KINDS)}, got {spec['kind']!r}")
    _check_base(spec["base"], w)
    if "symmetric_files" in spec and "symmetry" in spec:
        raise DatasetError(f"{w}: give symmetric_files or symmetry, not both")
    for key in ("files", "symmetric_files"):
        if key in spec:
            pattern = spec[key]
            _check_placeholders(pattern, {"{name}"}, w)
            if "{name}" not in pattern:
                raise DatasetError(f"{w}: {key} = {pattern!r} must contain {{name}}")
            for n in names:
                path = root / pattern.replace("{name}", n)
                if not path.is_file():
                    raise DatasetError(f"{w}: ground-truth file missing for shape {n!r}: {path}")
    landmark_names, first = None, 0
    if "names" in spec:
        landmark_names, first = _read_landmark_names(root / spec["names"])
    mirror_pairs, symmetry_path = None, None
    if "symmetry" in spec:
        n_points = len(landmark_names) if landmark_names is not None else None
        symmetry_path = root / spec["symmetry"]
        mirror_pairs = _read_symmetry(symmetry_path, first, n_points)
    gt = _GroundTruth(
        kind=spec["kind"],
        files=spec["files"],
        base=spec["base"],
        symmetric_files=spec.get("symmetric_files"),
        mirror_pairs=mirror_pairs,
        symmetry_path=symmetry_path,
    )
    return gt, landmark_names


def _read_pairs(
    spec: dict | None, root: Path, collection_of: dict[str, str], where: str
) -> list[tuple[str, str]] | None:
    if spec is None:
        return None
    _check_table(spec, _PAIRS_SPEC, f"{where} [pairs]")
    path = root / spec["file"]
    if not path.is_file():
        raise DatasetError(f"{where} [pairs]: pairs file not found: {path}")
    pairs = []
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        fields = [f.strip() for f in line.split("\t")] if "\t" in line else line.split()
        if len(fields) != 2:
            raise DatasetError(f"{path}: line {k}: expected 'source<TAB>target', got {line!r}")
        for n in fields:
            if n not in collection_of:
                raise DatasetError(f"{path}: line {k}: unknown shape {n!r}")
        a, b = fields
        if collection_of[a] != collection_of[b]:
            raise DatasetError(
                f"{path}: line {k}: {a!r} and {b!r} are in different collections "
                f"({collection_of[a]!r}, {collection_of[b]!r})"
            )
        pairs.append((a, b))
    return pairs


def _parse_edge_path(
    rel: str, parts: tuple[str, str, str], source_first: bool, known: dict[str, str]
) -> list[tuple[str, str]]:
    """All ``(source, target)`` readings of ``rel`` = ``P0 X P1 Y P2`` with known names."""
    p0, p1, p2 = parts
    if not (rel.startswith(p0) and rel.endswith(p2)) or len(rel) < len(p0) + len(p2):
        return []
    middle = rel[len(p0) : len(rel) - len(p2)]
    readings = []
    # Names may contain the separator, so try every place it occurs.
    for i in range(1, len(middle)):
        if middle.startswith(p1, i) and i + len(p1) < len(middle):
            x, y = middle[:i], middle[i + len(p1) :]
            if x in known and y in known:
                readings.append((x, y) if source_first else (y, x))
    return readings


def _init_set(
    set_name: str, spec: dict, root: Path, collection_of: dict[str, str], where: str
) -> _InitSet:
    w = f"{where} [init_maps.{set_name}]"
    if not isinstance(spec, dict):
        raise DatasetError(f"{w}: must be a table")
    _check_table(spec, _INIT_SPEC, w)
    _check_base(spec["base"], w)
    pattern = spec["files"]
    _check_placeholders(pattern, {"{source}", "{target}"}, w)
    if pattern.count("{source}") != 1 or pattern.count("{target}") != 1:
        raise DatasetError(f"{w}: files = {pattern!r} must contain {{source}} and {{target}} once")
    i_s, i_t = pattern.index("{source}"), pattern.index("{target}")
    source_first = i_s < i_t
    first, second = sorted((i_s, i_t))
    len_first = len("{source}") if source_first else len("{target}")
    parts = (
        pattern[:first],
        pattern[first + len_first : second],
        pattern[second + len("{target}" if source_first else "{source}") :],
    )
    glob_pattern = "*".join(glob.escape(p) for p in parts)
    matches = sorted(glob.glob(glob_pattern, root_dir=root))
    if not matches:
        raise DatasetError(f"{w}: files = {pattern!r} matches no file under {root}")
    edges = set()
    unknown = []
    for rel in matches:
        rel_posix = Path(rel).as_posix()
        readings = _parse_edge_path(rel_posix, parts, source_first, collection_of)
        if not readings:
            unknown.append(rel_posix)
            continue
        if len(readings) > 1:
            raise DatasetError(
                f"{w}: {root / rel} is ambiguous: it reads as (source, target) = "
                + " or ".join(map(str, readings))
            )
        s, t = readings[0]
        if collection_of[s] != collection_of[t]:
            raise DatasetError(
                f"{w}: {root / rel} maps {s!r} to {t!r}, which are in different collections"
            )
        edges.add((s, t))
    if unknown:
        warnings.warn(
            f"{w}: ignored {len(unknown)} file(s) that name no pair of known shapes "
            f"(first: {unknown[0]})",
            UserWarning,
            stacklevel=4,
        )
    return _InitSet(files=pattern, base=spec["base"], edges=sorted(edges))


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
    _check_table(spec, _TOP_SPEC, where)

    mesh_paths = _find_meshes(root, spec["meshes"], where)
    names = list(mesh_paths)
    collections = _collections(spec.get("collections"), names, spec["name"], where)
    collection_of = {n: c for c, members in collections.items() for n in members}
    gt, landmark_names = _ground_truth(spec.get("ground_truth"), root, names, where)
    pairs = _read_pairs(spec.get("pairs"), root, collection_of, where)
    init = {
        set_name: _init_set(set_name, set_spec, root, collection_of, where)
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

"""The tables of a ``dataset.toml``: key specifications and one reader per table.

Each reader checks its table's keys and types against a spec (unknown keys, missing required
keys and values of the wrong type are errors), reads the files it names and raises
:class:`~czo.errors.DatasetError` naming the file, table and key.  The vocabulary is
documented in ``docs/datasets.md``; :func:`czo.datasets.described.load_dataset` calls these
readers in order.
"""

from __future__ import annotations

import glob
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from czo.errors import DatasetError
from czo.io.folders import edge_readings

__all__ = [
    "TOP_SPEC",
    "GroundTruth",
    "InitSet",
    "check_table",
    "collections_table",
    "ground_truth_table",
    "pairs_table",
    "init_maps_table",
]

GT_KINDS = ("template", "landmarks")

# key -> (type, required); a table is checked against its spec, unknown keys are errors.
TOP_SPEC = {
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
class GroundTruth:
    """The ``[ground_truth]`` table, with its symmetry file read."""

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
class InitSet:
    """One ``[init_maps.NAME]`` table and the edges ``(source, target)`` whose files exist."""

    files: str
    base: int
    edges: list[tuple[str, str]]


def check_table(table: dict, spec: dict, where: str) -> None:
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


def collections_table(
    spec: dict | None, names: list[str], dataset_name: str, where: str
) -> dict[str, list[str]]:
    if spec is None:
        return {dataset_name: list(names)}
    check_table(spec, _COLLECTIONS_SPEC, f"{where} [collections]")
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


def _text(path: Path) -> str:
    """The UTF-8 text of a file the description points to; names it when it is not text."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DatasetError(
            f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})"
        ) from None


def _read_landmark_names(path: Path) -> tuple[list[str], int]:
    """Parse ``index: name`` lines; returns the names and the first index (0 or 1)."""
    if not path.is_file():
        raise DatasetError(f"landmark names file not found: {path}")
    indices, names = [], []
    for k, line in enumerate(_text(path).splitlines(), start=1):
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
    for k, line in enumerate(_text(path).splitlines(), start=1):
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


def ground_truth_table(
    spec: dict | None,
    root: Path,
    names: list[str],
    where: str,
) -> tuple[GroundTruth | None, list[str] | None]:
    if spec is None:
        return None, None
    w = f"{where} [ground_truth]"
    check_table(spec, _GT_SPEC, w)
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
    gt = GroundTruth(
        kind=spec["kind"],
        files=spec["files"],
        base=spec["base"],
        symmetric_files=spec.get("symmetric_files"),
        mirror_pairs=mirror_pairs,
        symmetry_path=symmetry_path,
    )
    return gt, landmark_names


def pairs_table(
    spec: dict | None, root: Path, collection_of: dict[str, str], where: str
) -> list[tuple[str, str]] | None:
    if spec is None:
        return None
    check_table(spec, _PAIRS_SPEC, f"{where} [pairs]")
    path = root / spec["file"]
    if not path.is_file():
        raise DatasetError(f"{where} [pairs]: pairs file not found: {path}")
    pairs = []
    for k, line in enumerate(_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        fields = [f.strip() for f in line.split("\t")] if "\t" in line else line.split()
        if len(fields) != 2:
            raise DatasetError(f"{path}: line {k}: expected 'source<TAB>target', got {line!r}")
        for n in fields:
            if n not in collection_of:
                raise DatasetError(f"{path}: line {k}: unknown shape {n!r}")
        a, b = fields
        if a == b:
            raise DatasetError(f"{path}: line {k}: pairs shape {a!r} with itself")
        if collection_of[a] != collection_of[b]:
            raise DatasetError(
                f"{path}: line {k}: {a!r} and {b!r} are in different collections "
                f"({collection_of[a]!r}, {collection_of[b]!r})"
            )
        pairs.append((a, b))
    return pairs


def init_maps_table(
    set_name: str, spec: dict, root: Path, collection_of: dict[str, str], where: str
) -> InitSet:
    w = f"{where} [init_maps.{set_name}]"
    if not isinstance(spec, dict):
        raise DatasetError(f"{w}: must be a table")
    check_table(spec, _INIT_SPEC, w)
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
        readings = edge_readings(rel_posix, parts, source_first, collection_of)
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
    return InitSet(files=pattern, base=spec["base"], edges=sorted(edges))

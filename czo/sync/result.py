"""The result of Consistent ZoomOut: per-shape embeddings, from which every pair's map follows.

:class:`CZOResult` implements :class:`czo.maps.result.MapResult`: ``p2p(i, j)`` is Eq. (5)
on the stored embeddings ``Psi_i = Phi_i Y_i`` for any pair, and ``to_arrays`` /
``from_arrays`` are the ``embeddings`` kind of the result file (``docs/results.md``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from czo.errors import ResultError
from czo.maps.convert import p2p_from_embeddings
from czo.maps.knn import Patches, mutual_nearest_neighbors_pruned, nearest_neighbors_pruned
from czo.maps.network import shape_index

__all__ = ["IterationRecord", "CZOResult"]

# Result format version 1 keyed the weights by the functional edge: its `weight_edges` row
# (a, b) is the point-wise edge (b, a) of later versions.
_FUNCTIONAL_WEIGHT_EDGES = 1


@dataclass(frozen=True)
class IterationRecord:
    """What one iteration did: its dimension, edge weights and time per stage (seconds).

    Attributes
    ----------
    k : spectral dimension of the iteration.
    weights : ``{(i, j): omega}``, the consistency weight of the point-wise edge ``(i, j)``
        (map ``T_ij``, encoded as ``C_ji``); CZO-iso weighs both directions of every pair.
    seconds : wall time per stage.
    latent_iterations : LOBPCG iterations of the iteration's latent solve: 0 where it was
        solved densely, ``None`` where none was recorded (``czo add``'s iterations, files
        written before the key).  Unlike the seconds, comparable between machines.
    """

    k: int
    weights: dict[tuple[int, int], float]
    seconds: dict[str, float]
    latent_iterations: int | None = None


@dataclass(eq=False)
class CZOResult:
    """Synchronised collection.

    Attributes
    ----------
    names : shape names, in network order
    embeddings : per shape ``(n_i, m)`` dense ``Psi_i = Phi_i Y_i``
    cclb : per shape ``(k, m)`` latent basis ``Y_i`` of the embeddings: the canonical
        consistent latent basis, orthonormalised per shape when ``params["orthonormalize"]``
    history : one :class:`IterationRecord` per dimension
    params : the parameters used
    patches : per shape the surface patches of its vertices
        (:func:`czo.geometry.shape.mesh_patches`; ``None`` for a shape below
        :data:`czo.maps.knn.PRUNE_MIN_POINTS` vertices), or ``None``.  Set by
        :meth:`ConsistentZoomOut.fit <czo.sync.consistent.ConsistentZoomOut.fit>` and kept in
        the result file (``patch_*`` keys, docs/results.md).  With them the dense maps of
        :meth:`p2p`, :meth:`p2p_pair` and :meth:`edge_maps` are searches pruned by the
        target's patches (:func:`czo.maps.knn.nearest_neighbors_pruned`): the minimisers of
        the full search in float64, and in float32 up to near-ties (8 of 150029 images of
        camel_gallop's 30 output maps); 1.4x faster for a pair of 5k-vertex shapes, 4.5x for
        20k and 80k (docs/benchmarks.md, "Pruned output maps").  Without them (a file
        written before the keys) every dense map is searched in full.
    """

    kind: ClassVar[str] = "embeddings"

    names: list[str]
    embeddings: list[np.ndarray]
    cclb: list[np.ndarray]
    history: list[IterationRecord] = field(default_factory=list)
    params: dict = field(default_factory=dict)
    patches: list[Patches | None] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.patches is None:
            return
        if len(self.patches) != len(self.embeddings):
            raise ValueError(
                f"CZOResult: {len(self.patches)} patches for {len(self.embeddings)} shapes"
            )
        for name, p, emb in zip(self.names, self.patches, self.embeddings, strict=True):
            if p is not None and p.n_points != emb.shape[0]:
                raise ValueError(
                    f"CZOResult: shape {name!r} has patches of {p.n_points} vertices for an "
                    f"embedding of {emb.shape[0]} rows"
                )

    def index(self, shape: int | str) -> int:
        """Position of a shape given by index or name."""
        return shape_index(self.names, shape)

    @property
    def n_vertices(self) -> tuple[int, ...]:
        """Vertex count ``n_i`` of each shape (rows of its embedding)."""
        return tuple(int(e.shape[0]) for e in self.embeddings)

    def p2p(
        self,
        i: int | str,
        j: int | str,
        *,
        vertices: np.ndarray | None = None,
        n_jobs: int | None = None,
        dtype: type = np.float32,
    ) -> np.ndarray:
        """Map ``T_ij : S_i -> S_j`` for any pair, by Eq. (5).

        Returns the dense map (int ``(n_i,)``), or with ``vertices`` (int ``(p,)``, vertices
        of ``S_i``) only their images (int ``(p,)``), searching just those rows; ``n_jobs``
        threads for the search (:func:`czo.maps.knn.nearest_neighbors`).  The search runs
        in ``dtype``: float32 by default (the precision the result file stores the
        embeddings in; twice as fast as float64, and measured harmless: docs/benchmarks.md,
        "bench-peers"), ``np.float64`` for the exact minimiser of the stored embeddings.
        The dense map is pruned by ``S_j``'s :attr:`patches` where it has them; chosen
        ``vertices`` are searched in full, so in float32 their images may differ from the
        dense map's rows at near-ties.
        """
        a, b = self.index(i), self.index(j)
        if vertices is not None:
            emb_i = self.embeddings[a][vertices]
            return p2p_from_embeddings(emb_i, self.embeddings[b], n_jobs=n_jobs, dtype=dtype)
        return self._dense(a, b, n_jobs, dtype)

    def _patches(self, a: int) -> Patches | None:
        """Shape ``a``'s :attr:`patches`, ``None`` where it or the result has none."""
        return None if self.patches is None else self.patches[a]

    def _dense(self, a: int, b: int, n_jobs: int | None, dtype: type) -> np.ndarray:
        """Dense ``T_ab`` (int64 ``(n_a,)``), pruned by ``S_b``'s patches (queries in
        ``S_a``'s patch order) where it has them."""
        pb = self._patches(b)
        if pb is None:
            return p2p_from_embeddings(
                self.embeddings[a], self.embeddings[b], n_jobs=n_jobs, dtype=dtype
            )
        pa = self._patches(a)
        return nearest_neighbors_pruned(
            self.embeddings[a],
            self.embeddings[b],
            pb,
            query_order=None if pa is None else pa.order,
            dtype=dtype,
            n_jobs=n_jobs,
        )

    def p2p_pair(
        self,
        i: int | str,
        j: int | str,
        *,
        n_jobs: int | None = None,
        dtype: type = np.float32,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Both dense maps of a pair, ``(T_ij (n_i,), T_ji (n_j,))``: from one score matrix,
        or two pruned searches between shapes with :attr:`patches`.

        Eq. (5) both ways (:func:`czo.maps.knn.mutual_nearest_neighbors`): half the
        arithmetic of ``p2p(i, j)`` and ``p2p(j, i)``.  The scores are rounded in another
        order than :meth:`p2p`'s, so in float32 a near-tie can go the other way (measured
        on camel_gallop and TOSCA_r horse: docs/benchmarks.md, "Closing the distance");
        ``dtype=np.float64`` gives the exact minimisers both ways.  Between two shapes with
        :attr:`patches` it is two pruned searches instead (:meth:`p2p` both ways: 1.4x
        faster at 5k vertices, 4.5x at 20k).
        """
        a, b = self.index(i), self.index(j)
        return mutual_nearest_neighbors_pruned(
            self.embeddings[a],
            self.embeddings[b],
            self._patches(a),
            self._patches(b),
            dtype=dtype,
            n_jobs=n_jobs,
        )

    def edge_maps(
        self,
        edges: Sequence[tuple[int, int]],
        *,
        n_jobs: int | None = None,
        dtype: type = np.float32,
    ) -> dict[tuple[int, int], np.ndarray]:
        """Dense maps ``{(i, j): T_ij (n_i,)}`` of the point-wise ``edges`` (shape indices):
        a pair with both directions among them by :meth:`p2p_pair` (one score matrix, or
        two pruned searches between shapes with :attr:`patches`), a single direction by
        :meth:`p2p`."""
        wanted = {(int(i), int(j)) for i, j in edges}
        out: dict[tuple[int, int], np.ndarray] = {}
        for i, j in sorted(wanted):
            if (i, j) in out:
                continue
            if i < j and (j, i) in wanted:
                out[(i, j)], out[(j, i)] = self.p2p_pair(i, j, n_jobs=n_jobs, dtype=dtype)
            else:  # its reverse is not wanted (pairs j < i were done with (j, i))
                out[(i, j)] = self.p2p(i, j, n_jobs=n_jobs, dtype=dtype)
        return {(int(i), int(j)): out[(int(i), int(j))] for i, j in edges}

    def fmap(self, i: int | str, j: int | str) -> np.ndarray:
        """Functional map ``C_ij = Y_j Y_i^+`` (``(k, k)``): functions of ``S_i`` to ``S_j``.

        The functional map of ``p2p(j, i)`` (Eq. 1) on the latent functions:
        ``C_ij Y_i = Y_j``.
        """
        a, b = self.index(i), self.index(j)
        return self.cclb[b] @ np.linalg.pinv(self.cclb[a])

    @property
    def seconds(self) -> dict[str, float]:
        """Total time per stage over all iterations."""
        tot: dict[str, float] = {}
        for rec in self.history:
            for s, t in rec.seconds.items():
                tot[s] = tot.get(s, 0.0) + t
        return tot

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``vertex_offsets``, ``embeddings`` (float32), ``cclb``, the ``history_*`` keys and,
        with :attr:`patches`, the ``patch_*`` keys."""
        offsets = np.concatenate([[0], np.cumsum(self.n_vertices)]).astype(np.int64)
        return {
            "vertex_offsets": offsets,
            "embeddings": np.vstack(self.embeddings).astype(np.float32),
            "cclb": np.stack(self.cclb).astype(np.float64),
            **_history_arrays(self.history),
            **_patch_arrays(self.patches),
        }

    @classmethod
    def from_arrays(
        cls,
        arrays: Mapping[str, np.ndarray],
        *,
        names: list[str],
        n_vertices: np.ndarray,
        params: dict,
        format_version: int,
    ) -> CZOResult:
        """The result of :meth:`to_arrays`'s arrays (embeddings back as float64).

        Files of format version 1 stored the functional edge of each weight: read back
        keyed by the point-wise edge like later versions.  Files without the ``patch_*``
        keys (written before them, or of results without patches) give ``patches=None``.
        """
        n = np.asarray(n_vertices)
        offsets = arrays["vertex_offsets"]
        emb = arrays["embeddings"]
        cclb = arrays["cclb"]
        if not np.array_equal(np.diff(offsets), n) or offsets[-1] != emb.shape[0]:
            raise ResultError("corrupt result file: embedding rows do not match shapes")
        if cclb.shape[0] != len(n) or cclb.shape[2] != emb.shape[1]:
            raise ResultError("corrupt result file: CCLB does not match embeddings")
        # A NaN edited in would give garbage maps (nearest neighbours of NaN rows), no error.
        rows_finite = np.isfinite(emb).all(axis=1)
        for t in range(len(n)):
            if not (rows_finite[offsets[t] : offsets[t + 1]].all() and np.isfinite(cclb[t]).all()):
                raise ResultError(
                    f"corrupt result file: shape {names[t]!r} has non-finite embedding or "
                    "CCLB values"
                )
        return cls(
            names=list(names),
            embeddings=[emb[offsets[t] : offsets[t + 1]].astype(np.float64) for t in range(len(n))],
            cclb=list(cclb),
            history=_history(arrays, format_version),
            params=params,
            patches=_patches_from_arrays(arrays, list(names), n),
        )


def _patch_arrays(patches: list[Patches | None] | None) -> dict[str, np.ndarray]:
    """The ``patch_*`` keys (docs/results.md): each shape's :class:`Patches` arrays, one
    after the other, for the shapes that have them; none without patches."""
    if patches is None:
        return {}
    held = [(t, p) for t, p in enumerate(patches) if p is not None]

    def cat(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([np.zeros(0, np.int32), *parts]).astype(np.int32)

    return {
        "patch_shapes": np.array([t for t, _ in held], dtype=np.int64),
        "patch_counts": np.array([p.n_patches for _, p in held], dtype=np.int64),
        "patch_order": cat([p.order for _, p in held]),
        "patch_starts": cat([p.starts for _, p in held]),
        "patch_reps": cat([p.reps for _, p in held]),
    }


def _patches_from_arrays(
    arrays: Mapping[str, np.ndarray], names: list[str], n_vertices: np.ndarray
) -> list[Patches | None] | None:
    """:func:`_patch_arrays` read back; ``ResultError`` naming the shape if they are damaged."""
    keys = ("patch_shapes", "patch_counts", "patch_order", "patch_starts", "patch_reps")
    present = [k for k in keys if k in arrays]
    if not present:
        return None
    if len(present) < len(keys):
        missing = ", ".join(k for k in keys if k not in arrays)
        raise ResultError(f"corrupt result file: {missing} missing beside {', '.join(present)}")
    values = [np.asarray(arrays[k]) for k in keys]
    for k, v in zip(keys, values, strict=True):
        if v.ndim != 1 or not np.issubdtype(v.dtype, np.integer):
            raise ResultError(
                f"corrupt result file: {k} must be a 1-D integer array, got {v.dtype} {v.shape}"
            )
    shapes, counts, order, starts, reps = (v.astype(np.int64) for v in values)
    n = len(names)
    if (
        shapes.size != counts.size
        or np.unique(shapes).size != shapes.size
        or (shapes < 0).any()
        or (shapes >= n).any()
        or (counts < 1).any()
    ):
        raise ResultError("corrupt result file: patch_shapes / patch_counts do not match shapes")
    sizes = np.asarray(n_vertices)[shapes]
    if order.size != sizes.sum() or starts.size != (counts + 1).sum() or reps.size != counts.sum():
        raise ResultError("corrupt result file: patch arrays of the wrong size")
    out: list[Patches | None] = [None] * n
    o = s = r = 0
    for t, c, size in zip(shapes.tolist(), counts.tolist(), sizes.tolist(), strict=True):
        try:
            out[t] = Patches(order[o : o + size], starts[s : s + c + 1], reps[r : r + c])
        except ValueError as exc:
            raise ResultError(
                f"corrupt result file: patches of shape {names[t]!r}: {exc}"
            ) from None
        o, s, r = o + size, s + c + 1, r + c
    return out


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
        "history_stages": np.array(stages, dtype=str).reshape(len(stages)),
        "history_seconds": seconds,
        "weight_edges": np.array(wedges, dtype=np.int64).reshape(-1, 2),
        "history_weights": weights,
        "history_latent_iterations": np.array(
            [-1 if rec.latent_iterations is None else rec.latent_iterations for rec in history],
            dtype=np.int64,
        ),
    }


def _history(arrays: Mapping[str, np.ndarray], version: int) -> list[IterationRecord]:
    ks = arrays["history_k"]
    stages = [str(s) for s in arrays["history_stages"]]
    seconds = arrays["history_seconds"]
    rows = arrays["weight_edges"].reshape(-1, 2)
    if version <= _FUNCTIONAL_WEIGHT_EDGES:
        rows = rows[:, ::-1]
    wedges = [(int(a), int(b)) for a, b in rows]
    weights = arrays["history_weights"]
    # Absent from files written before it: -1 throughout, read as None.
    its = np.full(len(ks), -1, dtype=np.int64)
    if "history_latent_iterations" in arrays:
        its = np.asarray(arrays["history_latent_iterations"])
        if its.shape != (len(ks),):
            raise ResultError(
                f"corrupt result file: history_latent_iterations has shape {its.shape}, "
                f"expected ({len(ks)},)"
            )
    out = []
    for t, k in enumerate(ks):
        secs = {s: float(seconds[t, c]) for c, s in enumerate(stages) if np.isfinite(seconds[t, c])}
        w = {e: float(weights[t, c]) for c, e in enumerate(wedges) if np.isfinite(weights[t, c])}
        out.append(IterationRecord(int(k), w, secs, None if its[t] < 0 else int(its[t])))
    return out

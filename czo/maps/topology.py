"""Network topologies: which pairs of shapes get an initial map.

An edge ``(i, j)`` asks for a point-wise map ``T_ij : S_i -> S_j`` between shapes ``i`` and
``j`` of ``0..n-1``; builders return directed edge lists (both directions of every pair
unless told otherwise), sorted, without self-loops or duplicates.

Choosing a topology
-------------------
Consistent ZoomOut handles any *connected* network, but denser networks are more robust to
bad initial maps (paper, Sec. 5.3): with more edges every shape takes part in more cycles,
so a wrong map is outvoted by the compositions around it.  The price grows with density:
one initial map and one refined functional map per edge (``n (n - 1)`` directed edges for
the complete graph), and the consistency voting visits every 3-cycle (``O(n^3)`` for the
complete graph, about ``n k^2`` for a ``k``-nearest-neighbour graph).  For large
collections :func:`knn_graph` keeps each shape linked to the ``k`` shapes most similar to it,
where initial maps are most likely to be good.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from czo.errors import NetworkError
from czo.geometry.mesh import Mesh, normalize_area
from czo.geometry.spectral import Basis, compute_basis

__all__ = [
    "complete_graph",
    "knn_graph",
    "shape_dna",
    "edges_from_list",
    "component_labels",
    "is_connected",
    "symmetrize_edges",
]


def symmetrize_edges(edges: Iterable[tuple[int, int]]) -> list[tuple[int, int]]:
    """Both directions of every edge, sorted, without duplicates or self-loops."""
    out = set()
    for i, j in edges:
        if i != j:
            out.update({(int(i), int(j)), (int(j), int(i))})
    return sorted(out)


def complete_graph(n: int, directed: bool = True) -> list[tuple[int, int]]:
    """All pairs of distinct shapes.

    Returns
    -------
    list of (i, j)
        ``n (n - 1)`` directed edges, or the ``n (n - 1) / 2`` pairs ``i < j`` when
        ``directed`` is False.
    """
    if n < 1:
        raise ValueError(f"need at least one shape, got n={n}")
    return [(i, j) for i in range(n) for j in range(n) if i != j and (directed or i < j)]


def component_labels(n: int, edges: Iterable[tuple[int, int]]) -> np.ndarray:
    """Connected-component label ``(n,)`` of every shape, edges taken as undirected."""
    edges = np.asarray(list(edges), dtype=np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def is_connected(n: int, edges: Iterable[tuple[int, int]]) -> bool:
    """Whether the ``n`` shapes form one component, edges taken as undirected."""
    if n <= 1:
        return n == 1
    return len(np.unique(component_labels(n, edges))) == 1


def shape_dna(shapes: Sequence[Mesh] | Sequence[Basis], n_eigenvalues: int = 20) -> np.ndarray:
    """Shape DNA (Reuter et al. 2006): the first non-zero Laplacian eigenvalues, area-scaled.

    Parameters
    ----------
    shapes : meshes (their basis is computed, cached, on an area-normalised copy) or bases
        (eigenvalues multiplied by the total mass, which makes them scale-invariant).
    n_eigenvalues : eigenvalues kept after the zero one.

    Returns
    -------
    ndarray, shape (n_shapes, n_eigenvalues)
        ``log`` of the eigenvalues, so Euclidean distances compare relative differences.
    """
    rows = []
    for s in shapes:
        if isinstance(s, Mesh):
            basis = compute_basis(normalize_area(s), n_eigenvalues + 1)
            evals = basis.evals
        else:
            if s.k < n_eigenvalues + 1:
                raise ValueError(f"basis has {s.k} eigenpairs, shape DNA needs {n_eigenvalues + 1}")
            evals = s.evals * float(s.mass.sum())
        rows.append(np.log(np.maximum(evals[1 : n_eigenvalues + 1], 1e-300)))
    return np.array(rows)


def knn_graph(
    shapes: Sequence[Mesh] | Sequence[Basis] | np.ndarray,
    k: int,
    *,
    n_eigenvalues: int = 20,
) -> list[tuple[int, int]]:
    """Link every shape with its ``k`` most similar shapes, in both directions, connected.

    Similarity is the Euclidean distance of a global descriptor: :func:`shape_dna` of meshes
    or bases, or the rows of a given ``(n_shapes, d)`` array.  The neighbour relation is
    symmetrised (an edge in both directions whenever either shape is among the other's
    ``k`` nearest); if the result is still disconnected, the cheapest edges of the minimum
    spanning tree of all distances that join different components are added (both ways).

    Parameters
    ----------
    shapes : meshes, bases, or a descriptor array ``(n_shapes, d)``.
    k : neighbours per shape (``k >= n - 1`` gives the complete graph).
    n_eigenvalues : shape DNA length when ``shapes`` are meshes or bases.

    Returns
    -------
    list of (i, j)
        Directed edges, sorted; the graph is connected.
    """
    if isinstance(shapes, np.ndarray):
        desc = np.asarray(shapes, dtype=np.float64)
        if desc.ndim != 2:
            raise ValueError(f"descriptor array must be (n_shapes, d), got shape {desc.shape}")
    else:
        desc = shape_dna(shapes, n_eigenvalues)
    n = desc.shape[0]
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if n < 2:
        return []
    dist = np.linalg.norm(desc[:, None, :] - desc[None, :, :], axis=2)
    np.fill_diagonal(dist, np.inf)
    nearest = np.argsort(dist, axis=1, kind="stable")[:, : min(k, n - 1)]
    edges = set(symmetrize_edges((i, int(j)) for i in range(n) for j in nearest[i]))
    if not is_connected(n, edges):
        parent = list(range(n))

        def find(a: int) -> int:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        for i, j in edges:
            parent[find(i)] = find(j)
        # Zero distances would vanish from the sparse tree: offset every weight.
        tree = minimum_spanning_tree(np.where(np.isfinite(dist), dist + 1e-12, 0.0)).tocoo()
        for t in np.argsort(tree.data, kind="stable"):
            i, j = int(tree.row[t]), int(tree.col[t])
            if find(i) != find(j):
                parent[find(i)] = find(j)
                edges.update({(i, j), (j, i)})
    return sorted(edges)


def edges_from_list(
    pairs: Iterable[tuple[str, str]], names: Sequence[str], *, symmetric: bool = False
) -> list[tuple[int, int]]:
    """Edges given by shape names, e.g. read from a ``test_pairs.txt`` file.

    Parameters
    ----------
    pairs : ``(name_i, name_j)`` pairs, each asking for ``T_ij``.
    names : name of every shape, in index order.
    symmetric : also add the reverse of every pair.

    Returns
    -------
    list of (i, j)
        In input order (each pair followed by its reverse if ``symmetric``), without
        duplicates.

    Raises
    ------
    NetworkError (a ValueError)
        For a name not in ``names`` (the message names it and the pair), a pair of one
        shape with itself, or duplicate names in ``names``.
    """
    index: dict[str, int] = {}
    for i, name in enumerate(names):
        if name in index:
            raise NetworkError(f"shape name {name!r} appears twice (indices {index[name]}, {i})")
        index[name] = i
    out: list[tuple[int, int]] = []
    seen = set()
    for t, pair in enumerate(pairs):
        if len(pair) != 2:
            raise NetworkError(f"pair {t} ({pair!r}) does not have two shape names")
        for name in pair:
            if name not in index:
                raise NetworkError(
                    f"pair {t} ({pair[0]!r}, {pair[1]!r}): unknown shape {name!r} "
                    f"(known: {len(names)} shapes, e.g. {list(names)[:3]!r})"
                )
        i, j = index[pair[0]], index[pair[1]]
        if i == j:
            raise NetworkError(f"pair {t}: shape {pair[0]!r} is paired with itself")
        for e in ((i, j), (j, i)) if symmetric else ((i, j),):
            if e not in seen:
                seen.add(e)
                out.append(e)
    return out

"""Vertex colours for pictures of meshes and maps.

Colours come from a mesh's own principal coordinates (:func:`vertex_colors`), optionally
under a checkerboard (:func:`checker_colors`).  A map ``p2p_domain_to_codomain`` (length
``domain.n_vertices``, ``docs/conventions.md``) is shown by colouring its codomain and
pulling the colours back to the domain, ``colors_domain = colors_codomain[p2p]``
(:func:`transfer_colors`); :mod:`czo.viz.plot` draws them.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata

from czo.geometry.mesh import Mesh
from czo.validation import check_indices

__all__ = [
    "vertex_colors",
    "checker_colors",
    "texture_colors",
    "transfer_colors",
    "check_map",
    "mesh_label",
    "principal_axes",
]

_SATURATION = 1.5


def principal_axes(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid ``(3,)`` and principal axes ``(3, 3)`` (rows, decreasing variance).

    Each axis is signed so that its largest component is positive, which keeps the result
    deterministic and keeps an axis-aligned "up" pointing up.
    """
    center = vertices.mean(axis=0)
    _, _, vt = np.linalg.svd(vertices - center, full_matrices=False)
    signs = np.sign(vt[np.arange(3), np.abs(vt).argmax(axis=1)])
    return center, vt * signs[:, None]


def _normalised_coordinates(mesh: Mesh) -> np.ndarray:
    """Vertices in the mesh's principal frame, each axis min-max scaled to ``[0, 1]``."""
    center, axes = principal_axes(mesh.vertices)
    x = (mesh.vertices - center) @ axes.T
    lo, hi = x.min(axis=0), x.max(axis=0)
    return (x - lo) / np.where(hi > lo, hi - lo, 1.0)


def vertex_colors(mesh: Mesh) -> np.ndarray:
    """Smooth, distinctive per-vertex colours from the mesh's normalised coordinates.

    The principal coordinates (largest variance first) become red, green and blue.  Each is
    the average of its min-max scaling and its rank scaling (so that a long thin part, like a
    tail, does not squeeze the rest into a narrow band of colour); saturation is then raised
    and black avoided so that the shading stays visible.

    Parameters
    ----------
    mesh : Mesh with ``n_vertices`` vertices.

    Returns
    -------
    colors : ndarray, shape (n_vertices, 3)
        RGB in ``[0, 1]``.
    """
    t = _normalised_coordinates(mesh)
    # Average ranks of ties keep the colours independent of the vertex numbering.
    rank = (rankdata(t, axis=0) - 1.0) / max(mesh.n_vertices - 1, 1)
    rgb = 0.08 + 0.9 * (0.5 * t + 0.5 * rank)
    grey = rgb.mean(axis=1, keepdims=True)
    return np.clip(grey + _SATURATION * (rgb - grey), 0.0, 1.0)


def checker_colors(mesh: Mesh, n_cells: int = 10) -> np.ndarray:
    """Vertex colours of a 3-D checkerboard laid over :func:`vertex_colors`.

    Cubic cells (``n_cells`` along the largest principal axis) alternate between the smooth
    colour and a pale version of it, so that a map shows both where regions go and how
    much it stretches or tears them.

    Parameters
    ----------
    mesh : Mesh with ``n_vertices`` vertices.
    n_cells : number of cells along the largest principal axis.

    Returns
    -------
    colors : ndarray, shape (n_vertices, 3)
        RGB in ``[0, 1]``.
    """
    center, axes = principal_axes(mesh.vertices)
    x = (mesh.vertices - center) @ axes.T
    cell = np.ptp(x[:, 0]) / n_cells
    parity = np.floor((x - x.min(axis=0)) / cell).astype(np.int64).sum(axis=1) % 2
    base = vertex_colors(mesh)
    return np.where(parity[:, None] == 1, 0.6 + 0.4 * base, base)


def mesh_label(mesh: Mesh, role: str) -> str:
    """``"{role} mesh 'name'"``, or ``"{role} mesh"`` for an unnamed mesh."""
    return f"{role} mesh {mesh.name!r}" if mesh.name else f"{role} mesh"


def check_map(
    p2p_domain_to_codomain: np.ndarray, domain: Mesh, codomain: Mesh, arg: str
) -> np.ndarray:
    """Check a map ``domain -> codomain`` for a picture; return it as int64 ``(n_d,)``.

    Raises
    ------
    czo.errors.MapError
        Naming ``arg`` and both meshes (:func:`czo.validation.check_indices`).
    """
    where = f"{arg} ({mesh_label(domain, 'domain')} -> {mesh_label(codomain, 'codomain')})"
    return check_indices(
        p2p_domain_to_codomain,
        codomain.n_vertices,
        where,
        length=domain.n_vertices,
        length_of="one per vertex of the domain",
    )


def texture_colors(mesh: Mesh, texture: str) -> np.ndarray:
    """:func:`vertex_colors` (``"color"``) or :func:`checker_colors` (``"checker"``)."""
    if texture == "color":
        return vertex_colors(mesh)
    if texture == "checker":
        return checker_colors(mesh)
    raise ValueError(f"unknown texture {texture!r} (use 'color' or 'checker')")


def transfer_colors(
    domain: Mesh,
    codomain: Mesh,
    p2p_domain_to_codomain: np.ndarray,
    *,
    texture: str = "color",
) -> tuple[np.ndarray, np.ndarray]:
    """Colour the codomain and pull the colours back to the domain through the map.

    Parameters
    ----------
    domain : Mesh with ``n_d`` vertices, where the map starts.
    codomain : Mesh with ``n_c`` vertices, the one that is coloured.
    p2p_domain_to_codomain : int ndarray, shape (n_d,)
        Vertex ``p`` of the domain goes to vertex ``p2p_domain_to_codomain[p]`` of the
        codomain.
    texture : ``"color"`` (:func:`vertex_colors`) or ``"checker"`` (:func:`checker_colors`).

    Returns
    -------
    colors_domain : ndarray, shape (n_d, 3)
        ``colors_codomain[p2p_domain_to_codomain]``.
    colors_codomain : ndarray, shape (n_c, 3)

    Raises
    ------
    czo.errors.MapError
        For a map of the wrong length or with indices out of range (the message names both
        meshes).
    ValueError
        For an unknown ``texture``.
    """
    p2p = check_map(p2p_domain_to_codomain, domain, codomain, "p2p_domain_to_codomain")
    colors_codomain = texture_colors(codomain, texture)
    return colors_codomain[p2p], colors_codomain

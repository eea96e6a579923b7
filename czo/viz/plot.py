"""Off-screen pictures of meshes, point-wise maps and error curves (PNG, matplotlib Agg).

Meshes are drawn by an orthographic projection done here and flat-shaded triangles painted
back to front into a 2-D :class:`~matplotlib.collections.PolyCollection`.  This is the
painter's algorithm that ``mplot3d`` uses, at the same speed, but the aspect ratio is exact,
the lighting follows the camera, and the mesh fills its panel instead of sitting small inside
``mplot3d``'s fixed margins around its 3-D box.  Nothing here uses pyplot or the global
backend: every figure is a :class:`matplotlib.figure.Figure` with its own ``FigureCanvasAgg``,
so importing or calling czo never changes the user's backend.

Maps follow ``docs/conventions.md``: a map ``p2p_domain_to_codomain`` (length
``domain.n_vertices``) is drawn by colouring its codomain and pulling the colours back to the
domain through the map (:func:`czo.viz.colors.transfer_colors`).  A good map therefore
paints each region of the domain with the colour of the region of the codomain it goes to.

The camera is shared by all panels of a picture.  By default it is chosen from the first
mesh: its principal axes are rotated so that the largest is horizontal, the second points
up and the view looks (slightly from above and the side) along the smallest one.  Pass
``view=(elev, azim)`` (degrees, matplotlib's convention, z up) to use the meshes' own
coordinates instead.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from czo.geometry.mesh import Mesh
from czo.io.atomic import atomic_write
from czo.viz.colors import check_map, mesh_label, principal_axes, texture_colors, transfer_colors

__all__ = [
    "render_meshes",
    "render_color_transfer",
    "render_map_grid",
    "plot_error_curves",
]

_DPI = 100
_AUTO_VIEW = (12.0, -72.0)  # a little above and to the side of the smallest principal axis
_LIGHT = np.array([-0.35, 0.5, 0.8]) / np.linalg.norm([-0.35, 0.5, 0.8])  # screen frame
_AMBIENT = 0.3
_PANEL_HEIGHT_PX = 360
_TITLE_PX = 34
_TITLE_FONTSIZE = 13


def _view_basis(elev: float, azim: float) -> np.ndarray:
    """Rows: screen right, screen up, towards the eye (a right-handed frame), for z up."""
    el, az = math.radians(elev), math.radians(azim)
    eye = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    return np.stack([right, np.cross(eye, right), eye])


def _camera(first: Mesh, view: tuple[float, float] | None) -> np.ndarray:
    """World -> screen rotation ``(3, 3)``: rows are screen right, up and towards the eye."""
    if view is not None:
        return _view_basis(*view)
    _, axes = principal_axes(first.vertices)
    # Largest principal axis -> x, second -> z (up), smallest -> y (depth); keep it a proper
    # rotation, or the picture would be mirrored.
    world = np.stack([axes[0], axes[2], axes[1]])
    if np.linalg.det(world) < 0:
        world[1] *= -1
    return _view_basis(*_AUTO_VIEW) @ world


def _shaded_face_colors(p: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """Mean vertex colour of each face times two-sided Lambert shading, shape (m, 3)."""
    v0, v1, v2 = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    n = np.cross(v1 - v0, v2 - v0)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    # Two-sided: orientation of the input meshes is not guaranteed consistent.
    shade = _AMBIENT + (1.0 - _AMBIENT) * np.abs(n @ _LIGHT)
    return np.clip(colors[faces].mean(axis=1) * shade[:, None], 0.0, 1.0)


def _check_colors(colors: np.ndarray, mesh: Mesh, i: int) -> np.ndarray:
    colors = np.asarray(colors, dtype=np.float64)
    if colors.shape != (mesh.n_vertices, 3):
        raise ValueError(
            f"colors[{i}] for {mesh_label(mesh, 'the')} must have shape "
            f"({mesh.n_vertices}, 3), got {colors.shape}"
        )
    if not np.isfinite(colors).all():
        raise ValueError(f"colors[{i}] for {mesh_label(mesh, 'the')} has non-finite values")
    return colors


def _save_png(fig: Figure, path: str | os.PathLike) -> Path:
    """Write the figure as PNG atomically: a temporary file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, FigureCanvasAgg(fig).print_png)


def render_meshes(
    meshes: Sequence[Mesh],
    colors: Sequence[np.ndarray],
    path: str | os.PathLike,
    titles: Sequence[str] | None = None,
    *,
    view: tuple[float, float] | None = None,
    size_px: tuple[int, int] | None = None,
    ncols: int | None = None,
) -> Path:
    """Render meshes side by side (or in a grid), coloured per vertex, to a PNG file.

    Faces get the mean colour of their vertices times Lambert shading from a light fixed
    relative to the camera.  All panels share one camera and one scale, so relative sizes
    are kept.

    Parameters
    ----------
    meshes : sequence of Mesh, the ``i``-th with ``n_i`` vertices.
    colors : sequence of ndarray, the ``i``-th of shape (n_i, 3)
        RGB in ``[0, 1]`` (clipped) per vertex.
    path : output PNG file; its folder is created if needed.
    titles : one title per mesh; default the mesh names.
    view : ``(elev, azim)`` in degrees in the meshes' coordinates (z up); default a view
        along the smallest principal axis of the first mesh (see the module docstring).
    size_px : ``(width, height)`` of the image in pixels; default from the panel count and
        the meshes' projected aspect ratio.
    ncols : panels per row; default all in one row.

    Returns
    -------
    Path of the written PNG.
    """
    meshes = list(meshes)
    if not meshes:
        raise ValueError("render_meshes needs at least one mesh")
    if len(colors) != len(meshes):
        raise ValueError(f"got {len(colors)} color arrays for {len(meshes)} meshes")
    titles = [m.name for m in meshes] if titles is None else list(titles)
    if len(titles) != len(meshes):
        raise ValueError(f"got {len(titles)} titles for {len(meshes)} meshes")
    colors = [_check_colors(c, m, i) for i, (c, m) in enumerate(zip(colors, meshes, strict=True))]

    rot = _camera(meshes[0], view)
    projected = []
    for m in meshes:
        p = m.vertices @ rot.T
        p -= (p.min(axis=0) + p.max(axis=0)) / 2  # centre each mesh in its panel
        projected.append(p)
    half = 1.04 * np.max([np.abs(p[:, :2]).max(axis=0) for p in projected], axis=0)
    # A flat mesh seen edge on has zero height; keep the axis limits non-degenerate.
    half = np.maximum(half, 1e-12 * half.max() + 1e-300)

    ncols = len(meshes) if ncols is None else max(1, min(ncols, len(meshes)))
    nrows = math.ceil(len(meshes) / ncols)
    if size_px is None:
        aspect = float(np.clip(half[0] / half[1], 0.6, 1.8))
        size_px = (
            ncols * round(aspect * _PANEL_HEIGHT_PX),
            nrows * (_PANEL_HEIGHT_PX + _TITLE_PX),
        )
    width, height = int(size_px[0]), int(size_px[1])
    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI, facecolor="white")
    title_frac = min(_TITLE_PX / (height / nrows), 0.3)

    for i, (m, p, c, title) in enumerate(zip(meshes, projected, colors, titles, strict=True)):
        row, col = divmod(i, ncols)
        left, top = col / ncols, 1.0 - row / nrows
        ax = fig.add_axes((left, top - 1.0 / nrows, 1.0 / ncols, (1.0 - title_frac) / nrows))
        ax.set_axis_off()
        ax.set_xlim(-half[0], half[0])
        ax.set_ylim(-half[1], half[1])
        ax.set_aspect("equal", adjustable="box")
        face_rgb = _shaded_face_colors(p, m.faces, c)
        order = np.argsort(p[m.faces, 2].mean(axis=1), kind="stable")  # far to near
        tris = p[:, :2][m.faces[order]]
        # Edges in the face colour hide the hairline seams antialiasing leaves between faces.
        ax.add_collection(
            PolyCollection(
                tris,
                facecolors=face_rgb[order],
                edgecolors=face_rgb[order],
                linewidths=0.3,
                antialiased=True,
            )
        )
        if title:
            fig.text(
                left + 0.5 / ncols,
                top - 0.15 * title_frac / nrows,
                title,
                ha="center",
                va="top",
                fontsize=_TITLE_FONTSIZE,
            )
    return _save_png(fig, path)


def render_color_transfer(
    domain: Mesh,
    codomain: Mesh,
    p2p_domain_to_codomain: np.ndarray,
    path: str | os.PathLike,
    *,
    titles: Sequence[str] | None = None,
    texture: str = "color",
    view: tuple[float, float] | None = None,
    size_px: tuple[int, int] | None = None,
) -> Path:
    """Picture of the map ``domain -> codomain`` as colour transfer.

    The domain (left) is painted with the colours of the codomain (right) pulled back
    through the map: each vertex of the domain takes the colour of its image.

    Parameters
    ----------
    domain : Mesh with ``n_d`` vertices, coloured by ``colors_codomain[p2p_domain_to_codomain]``.
    codomain : Mesh with ``n_c`` vertices, coloured by ``texture``.
    p2p_domain_to_codomain : int ndarray, shape (n_d,)
        Vertex ``p`` of the domain goes to vertex ``p2p_domain_to_codomain[p]`` of the
        codomain.
    path : output PNG file.
    titles : the two panel titles (domain first); default
        ``"{domain} -> {codomain}"`` and ``"{codomain} (colours)"``.
    texture : ``"color"`` (smooth colours) or ``"checker"`` (checkerboard over them).
    view, size_px : as in :func:`render_meshes`.

    Returns
    -------
    Path of the written PNG.

    Raises
    ------
    czo.errors.MapError
        For a map of the wrong length or with indices out of range; the message names both
        meshes.
    """
    colors_domain, colors_codomain = transfer_colors(
        domain, codomain, p2p_domain_to_codomain, texture=texture
    )
    if titles is None:
        d, c = domain.name or "domain", codomain.name or "codomain"
        titles = (f"{d} -> {c}", f"{c} (colours)")
    return render_meshes(
        [domain, codomain],
        [colors_domain, colors_codomain],
        path,
        titles,
        view=view,
        size_px=size_px,
    )


def render_map_grid(
    codomain: Mesh,
    domains: Sequence[Mesh],
    p2p_domains_to_codomain: Sequence[np.ndarray],
    path: str | os.PathLike,
    titles: Sequence[str] | None = None,
    *,
    texture: str = "color",
    ncols: int | None = None,
    view: tuple[float, float] | None = None,
    size_px: tuple[int, int] | None = None,
) -> Path:
    """Grid picture of maps from many shapes (domains) to one (the codomain).

    The codomain comes first, coloured by ``texture``; domain ``d`` is coloured by
    ``colors_codomain[p2p_domains_to_codomain[d]]``.

    Parameters
    ----------
    codomain : Mesh with ``n_c`` vertices.
    domains : sequence of Mesh, the ``d``-th with ``n_d`` vertices.
    p2p_domains_to_codomain : sequence of int ndarray, the ``d``-th of shape (n_d,)
        Vertex ``p`` of domain ``d`` goes to vertex ``p2p_domains_to_codomain[d][p]`` of
        the codomain.
    path : output PNG file.
    titles : ``1 + len(domains)`` titles (codomain first); default the mesh names.
    texture : ``"color"`` or ``"checker"``, as in :func:`transfer_colors`.
    ncols : panels per row; default about ``sqrt(1 + len(domains))``, at most 6.
    view, size_px : as in :func:`render_meshes`.

    Returns
    -------
    Path of the written PNG.
    """
    domains = list(domains)
    if len(p2p_domains_to_codomain) != len(domains):
        raise ValueError(f"got {len(p2p_domains_to_codomain)} maps for {len(domains)} domains")
    colors_codomain = texture_colors(codomain, texture)
    colors_domains = [
        colors_codomain[check_map(p2p, domain, codomain, f"p2p_domains_to_codomain[{d}]")]
        for d, (domain, p2p) in enumerate(zip(domains, p2p_domains_to_codomain, strict=True))
    ]
    if titles is None:
        titles = [f"{codomain.name or 'codomain'} (colours)"]
        titles += [m.name or f"domain {d}" for d, m in enumerate(domains)]
    n = 1 + len(domains)
    ncols = ncols or min(6, math.ceil(math.sqrt(n)))
    return render_meshes(
        [codomain, *domains],
        [colors_codomain, *colors_domains],
        path,
        titles,
        view=view,
        size_px=size_px,
        ncols=ncols,
    )


def plot_error_curves(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | os.PathLike,
    *,
    title: str = "",
    xlabel: str = "normalised geodesic error",
    ylabel: str = "fraction of points",
    mean_errors: Mapping[str, float] | None = None,
    size_px: tuple[int, int] = (720, 540),
) -> Path:
    """Cumulative error curves, one line per method, to a PNG file.

    Parameters
    ----------
    curves : method name -> ``(thresholds, fractions)``, both 1-D of the same length
        ``(n_thresholds,)``: the fraction of points whose error is at most each threshold.
    path : output PNG file.
    title, xlabel, ylabel : figure texts.
    mean_errors : method name -> mean error, shown in the legend where given.
    size_px : ``(width, height)`` of the image in pixels.

    Returns
    -------
    Path of the written PNG.
    """
    if not curves:
        raise ValueError("plot_error_curves needs at least one curve")
    mean_errors = mean_errors or {}
    width, height = int(size_px[0]), int(size_px[1])
    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI, facecolor="white")
    ax = fig.add_subplot()
    x_max = 0.0
    for name, (x, y) in curves.items():
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if x.ndim != 1 or x.shape != y.shape or x.size == 0:
            raise ValueError(
                f"curve {name!r}: thresholds and fractions must be 1-D of the same non-zero "
                f"length, got shapes {x.shape} and {y.shape}"
            )
        label = f"{name} (mean {mean_errors[name]:.3f})" if name in mean_errors else name
        ax.plot(x, y, linewidth=2.2, label=label)
        x_max = max(x_max, float(x.max()))
    ax.set_xlim(0.0, x_max if x_max > 0 else 1.0)
    ax.set_ylim(0.0, 1.02)  # room for curves that reach 1
    ax.grid(True, alpha=0.35)
    ax.set_xlabel(xlabel, fontsize=13)
    ax.set_ylabel(ylabel, fontsize=13)
    ax.tick_params(labelsize=11)
    if title:
        ax.set_title(title, fontsize=14)
    ax.legend(loc="lower right", fontsize=11, framealpha=0.9)
    fig.tight_layout()
    return _save_png(fig, path)

"""Tests for czo.viz (plot, colors): PNG output, colour transfer through maps, input validation."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from czo.errors import MapError
from czo.geometry.mesh import Mesh
from czo.viz import plot
from czo.viz.colors import checker_colors, transfer_colors, vertex_colors
from tests.conftest import run_python

REPO = Path(__file__).resolve().parents[1]


def torus(nu: int = 40, nv: int = 20, name: str = "torus") -> Mesh:
    """Closed torus with ``nu * nv`` vertices and ``2 * nu * nv`` faces."""
    u, v = np.meshgrid(
        np.linspace(0, 2 * np.pi, nu, endpoint=False),
        np.linspace(0, 2 * np.pi, nv, endpoint=False),
        indexing="ij",
    )
    ring = 1.0 + 0.35 * np.cos(v)
    vertices = np.stack([ring * np.cos(u), ring * np.sin(u), 0.35 * np.sin(v)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = i * nv + j, (i + 1) % nu * nv + j
    c, d = (i + 1) % nu * nv + (j + 1) % nv, i * nv + (j + 1) % nv
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
    return Mesh(vertices, faces.astype(np.int64), name=name)


def bumpy_sphere(n: int = 600, seed: int = 0, name: str = "bumpy") -> Mesh:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    faces = ConvexHull(p).simplices.astype(np.int64)
    r = 1.0 + 0.15 * np.sin(3 * p[:, 0]) * np.cos(2 * p[:, 1])
    return Mesh(p * r[:, None] * [1.6, 1.0, 0.7], faces, name=name)


def permuted_copy(mesh: Mesh, seed: int = 1) -> tuple[Mesh, np.ndarray]:
    """The same surface with shuffled vertex numbering, and the map copy -> original."""
    perm = np.random.default_rng(seed).permutation(mesh.n_vertices)  # new q is old perm[q]
    inverse = np.argsort(perm)
    copy = Mesh(mesh.vertices[perm], inverse[mesh.faces], name=f"{mesh.name}_shuffled")
    return copy, perm


def assert_picture(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """Read back a PNG and check it is a real, non-trivial picture; return its RGB."""
    assert path.is_file()
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    if size is not None:
        assert img.shape[:2] == (size[1], size[0])
    rgb = img[..., :3]
    assert (rgb < 0.97).any(axis=2).mean() > 0.05  # not mostly white background
    assert len(np.unique((rgb * 255).round().reshape(-1, 3), axis=0)) > 50
    return rgb


def test_vertex_colors_are_valid_smooth_and_varied():
    mesh = torus()
    colors = vertex_colors(mesh)
    assert colors.shape == (mesh.n_vertices, 3)
    assert colors.min() >= 0.0 and colors.max() <= 1.0
    assert len(np.unique(colors.round(3), axis=0)) > 0.9 * mesh.n_vertices
    assert np.ptp(colors, axis=0).min() > 0.5  # every channel is used
    # Smooth: colours change little across any edge.
    edges = mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    assert np.abs(colors[edges[:, 0]] - colors[edges[:, 1]]).max() < 0.25
    np.testing.assert_array_equal(colors, vertex_colors(mesh))


def test_checker_colors_alternate_between_two_shades():
    mesh = bumpy_sphere()
    checker = checker_colors(mesh)
    base = vertex_colors(mesh)
    assert checker.shape == base.shape
    assert checker.min() >= 0.0 and checker.max() <= 1.0
    plain = np.isclose(checker, base).all(axis=1)
    assert 0.2 < plain.mean() < 0.8
    np.testing.assert_allclose(checker[~plain], 0.6 + 0.4 * base[~plain])


def test_identity_map_gives_the_domain_the_codomain_colours():
    codomain = torus()
    for texture in ("color", "checker"):
        colors_domain, colors_codomain = transfer_colors(
            codomain, codomain, np.arange(codomain.n_vertices), texture=texture
        )
        np.testing.assert_array_equal(colors_domain, colors_codomain)
    # Same surface, new numbering: the true map pulls back the colour of each point.
    codomain = bumpy_sphere()
    domain, p2p_domain_to_codomain = permuted_copy(codomain)
    colors_domain, colors_codomain = transfer_colors(
        domain=domain, codomain=codomain, p2p_domain_to_codomain=p2p_domain_to_codomain
    )
    np.testing.assert_array_equal(colors_codomain, vertex_colors(codomain))
    np.testing.assert_array_equal(colors_domain, colors_codomain[p2p_domain_to_codomain])
    np.testing.assert_allclose(colors_domain, vertex_colors(domain), atol=1e-12)


def test_render_color_transfer_draws_the_domain_in_the_codomain_colours(tmp_path, monkeypatch):
    codomain = bumpy_sphere(name="b")
    domain, p2p_domain_to_codomain = permuted_copy(codomain)
    seen = {}
    real = plot.render_meshes

    def spy(meshes, colors, path, titles=None, **kwargs):
        seen["meshes"], seen["colors"], seen["titles"] = meshes, colors, titles
        return real(meshes, colors, path, titles, **kwargs)

    monkeypatch.setattr(plot, "render_meshes", spy)
    out = plot.render_color_transfer(
        domain=domain,
        codomain=codomain,
        p2p_domain_to_codomain=p2p_domain_to_codomain,
        path=tmp_path / "t.png",
    )
    assert out == tmp_path / "t.png"
    assert seen["meshes"] == [domain, codomain]  # read left to right: domain -> codomain
    np.testing.assert_array_equal(seen["colors"][1], vertex_colors(codomain))
    np.testing.assert_array_equal(
        seen["colors"][0], vertex_colors(codomain)[p2p_domain_to_codomain]
    )
    assert seen["titles"] == ("b_shuffled -> b", "b (colours)")


@pytest.mark.parametrize("texture", ["color", "checker"])
def test_render_color_transfer_writes_a_real_png(tmp_path, texture):
    domain, codomain = bumpy_sphere(seed=0, name="a"), bumpy_sphere(seed=1, name="b")
    p2p = np.random.default_rng(0).integers(0, codomain.n_vertices, domain.n_vertices)
    path = plot.render_color_transfer(
        domain, codomain, p2p, tmp_path / "sub" / "pair.png", texture=texture, size_px=(641, 333)
    )
    assert_picture(path, (641, 333))
    assert sorted(p.name for p in path.parent.iterdir()) == ["pair.png"]  # no temp files


def test_render_meshes_default_size_view_and_overwrite(tmp_path):
    meshes = [torus(), bumpy_sphere()]
    colors = [vertex_colors(m) for m in meshes]
    path = tmp_path / "two.png"
    plot.render_meshes(meshes, colors, path, ["a", "b"])
    first = assert_picture(path)
    assert first.shape[1] > first.shape[0]  # two panels side by side
    plot.render_meshes(meshes, colors, path, view=(30.0, -60.0), size_px=(500, 250))
    assert_picture(path, (500, 250))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two.png"]


def test_render_map_grid(tmp_path):
    codomain = bumpy_sphere(name="src")
    domains = [permuted_copy(codomain, seed=s)[0] for s in (1, 2, 3)]
    maps = [permuted_copy(codomain, seed=s)[1] for s in (1, 2, 3)]
    path = plot.render_map_grid(codomain, domains, maps, tmp_path / "grid.png")
    rgb = assert_picture(path)
    assert rgb.shape[0] > 1.5 * 360  # 2 x 2 grid


def test_render_5k_vertex_pair(tmp_path):
    codomain = torus(100, 50)
    assert (codomain.n_vertices, codomain.n_faces) == (5000, 10000)
    domain, p2p_domain_to_codomain = permuted_copy(codomain)
    plot.render_color_transfer(domain, codomain, p2p_domain_to_codomain, tmp_path / "big.png")
    assert_picture(tmp_path / "big.png")


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros(10, dtype=np.int64), r"has 10 entries, expected 800"),
        (np.zeros((800, 1), dtype=np.int64), r"1-D index array, got shape \(800, 1\)"),
        (np.full(800, 600), "out of range"),
        (np.full(800, -1), "out of range"),
        (np.zeros(800), "integer"),
    ],
)
def test_bad_maps_raise_naming_the_meshes(tmp_path, bad, message):
    codomain, domain = bumpy_sphere(name="cat0"), torus(name="cat1")  # 600 and 800 vertices
    path = tmp_path / "bad.png"
    with pytest.raises(MapError, match=message) as info:
        plot.render_color_transfer(domain, codomain, bad, path)
    assert "domain mesh 'cat1' -> codomain mesh 'cat0'" in str(info.value)
    with pytest.raises(ValueError, match=r"p2p_domains_to_codomain\[1\].*'cat1'.*'cat0'"):
        plot.render_map_grid(codomain, [codomain, domain], [np.arange(600), bad], path)
    assert not path.exists()


def test_other_bad_inputs(tmp_path):
    mesh = torus()
    with pytest.raises(ValueError, match="unknown texture"):
        transfer_colors(mesh, mesh, np.arange(mesh.n_vertices), texture="plaid")
    with pytest.raises(ValueError, match=r"colors\[0\].*'torus'.*\(800, 3\)"):
        plot.render_meshes([mesh], [np.zeros((799, 3))], tmp_path / "x.png")
    with pytest.raises(ValueError, match="1 color arrays for 2 meshes"):
        plot.render_meshes([mesh, mesh], [vertex_colors(mesh)], tmp_path / "x.png")
    with pytest.raises(ValueError, match="same non-zero length"):
        plot.plot_error_curves({"a": (np.arange(3), np.arange(4))}, tmp_path / "c.png")


def test_plot_error_curves_three_methods(tmp_path):
    x = np.linspace(0.0, 0.25, 60)
    curves = {
        "ZoomOut": (x, 1 - np.exp(-30 * x)),
        "Consistent ZoomOut": (x, 1 - np.exp(-45 * x)),
        "initial": (x, np.minimum(1.0, 5 * x)),
    }
    path = plot.plot_error_curves(
        curves,
        tmp_path / "curves.png",
        title="synthetic",
        mean_errors={"ZoomOut": 0.033, "Consistent ZoomOut": 0.022},
    )
    assert_picture(path, (720, 540))


@pytest.mark.slow
def test_rendering_leaves_the_pyplot_backend_alone(tmp_path):
    code = (
        "import sys, numpy as np\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from czo.viz import plot\n"
        "from czo.geometry.mesh import Mesh\n"
        "m = Mesh(np.eye(3), np.array([[0, 1, 2]]))\n"
        "plot.render_meshes([m], [np.ones((3, 3)) / 2], sys.argv[2])\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    proc = run_python("-c", code, REPO, tmp_path / "t.png", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "t.png").is_file()

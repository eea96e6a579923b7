import warnings

import numpy as np
import pytest

from czo.errors import MeshError
from czo.geometry.mesh import normalize_area, vertex_areas
from czo.io.meshes import load_mesh, save_off

TRI_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
TRI_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def write(tmp_path, text, name="m.off"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_off_keeps_every_bit_of_a_mesh_far_from_the_origin(tmp_path):
    rng = np.random.default_rng(0)
    far = TRI_V * rng.uniform(0.5, 2.0, TRI_V.shape) + 1e8  # 10 digits would round to 1e8 + 1
    save_off(tmp_path / "far.off", far, TRI_F)
    np.testing.assert_array_equal(load_mesh(tmp_path / "far.off").vertices, far)


TET_OFF = "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"


@pytest.mark.parametrize(
    "text",
    [
        TET_OFF,
        TET_OFF.replace("0 0 1\n", "0 0 1 # apex\n"),  # a comment
        TET_OFF.replace("1 0 0\n", "1 0 0\n\n"),  # a blank line among the vertices
        TET_OFF.replace("OFF\n4 4 0\n", "OFF 4 4 0\n"),  # counts on the header line
        TET_OFF.replace("0 1 0\n", "0 1 0 0.5\n"),  # a fourth field (a colour)
        TET_OFF.replace("3 1 2 3\n", "3 1 2 3 255 0 0\n"),  # a face colour
        TET_OFF.replace("1 0 0\n", "1 nan 0\n"),
        TET_OFF.replace("3 1 2 3\n", "3 1 2 4\n"),  # out of range
        TET_OFF.replace("3 1 2 3\n", "4 1 2 3 0\n"),  # a polygon
        TET_OFF.replace("4 4 0", "\u00b2 4 0"),  # a digit that int() does not read
    ],
)
def test_off_common_layout_reader_matches_the_line_reader_or_leaves_it_the_file(text, tmp_path):
    import czo.io.meshes as meshes

    path = write(tmp_path, text)
    common = meshes._off_common(path.read_bytes())
    if text != TET_OFF:  # anything but the plain layout goes to the line reader
        assert common is None
        return
    v, f = common
    np.testing.assert_array_equal(v, TRI_V)
    np.testing.assert_array_equal(f, TRI_F)
    assert v.dtype == np.float64 and f.dtype == np.int64


def test_off_roundtrip_and_area_normalisation(tmp_path):
    p = tmp_path / "tet.off"
    save_off(p, TRI_V, TRI_F)
    m = load_mesh(p)
    assert m.name == "tet" and m.n_vertices == 4 and m.n_faces == 4
    np.testing.assert_allclose(m.vertices, TRI_V)
    area = 1.5 + np.sqrt(3) / 2
    assert m.area == pytest.approx(area)
    n = normalize_area(m)
    assert n.area == pytest.approx(1.0)
    assert n.scale == pytest.approx(1 / np.sqrt(area))
    np.testing.assert_allclose(vertex_areas(n.vertices, n.faces).sum(), 1.0)


def test_off_counts_on_header_line(tmp_path):
    p = write(tmp_path, "OFF 3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    assert load_mesh(p).n_faces == 1


@pytest.mark.parametrize("suffix", [".obj", ".ply"])
def test_obj_and_ply_through_trimesh(tmp_path, suffix):
    import trimesh

    p = tmp_path / f"tet{suffix}"
    trimesh.Trimesh(TRI_V, TRI_F, process=False).export(p)
    m = load_mesh(p)
    np.testing.assert_allclose(m.vertices, TRI_V)
    np.testing.assert_array_equal(m.faces, TRI_F)


@pytest.mark.parametrize(
    "text, message",
    [
        ("OFF\n3 1 0\n0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n", "non-finite"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "out of range"),
        ("OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n4 0 1 2 3\n", "non-triangle"),
        ("OFF\n0 0 0\n", "no vertices"),
        ("OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "cut short"),
        ("PLY\n", "not an OFF file"),
        ("OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n5 5 5\n3 0 1 2\n", "not referenced"),
        # Vertex 3 is used, but only by a zero-area face: the message must not deny it.
        (
            "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n2 0 0\n3 0 1 2\n3 0 1 3\n",
            r"^(?!.*not referenced).*1 vertices belong only to the degenerate faces removed",
        ),
    ],
)
def test_bad_meshes_name_the_file(tmp_path, text, message):
    p = write(tmp_path, text, "broken.off")
    # A degenerate face is removed with a warning before the error.
    with pytest.raises(MeshError, match=message) as exc, warnings.catch_warnings():
        warnings.filterwarnings("ignore", ".*removed .* degenerate", UserWarning)
        load_mesh(p)
    assert "broken.off" in str(exc.value)


def test_missing_file_and_format(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.off"):
        load_mesh(tmp_path / "nope.off")
    with pytest.raises(MeshError, match="unsupported"):
        load_mesh(write(tmp_path, "x", "a.stl"))


def test_degenerate_faces_removed_with_warning(tmp_path):
    text = "OFF\n4 3 0\n0 0 0\n1 0 0\n0 1 0\n2 0 0\n3 0 1 2\n3 0 1 3\n3 1 1 2\n"
    with pytest.warns(UserWarning, match="removed 2 degenerate"):
        m = load_mesh(write(tmp_path, text), drop_unreferenced=True)
    assert m.n_faces == 1
    # Vertex 3 only belonged to a zero-area face: dropped, numbering recorded.
    np.testing.assert_array_equal(m.original_index, [0, 1, 2])

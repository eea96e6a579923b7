"""Tests for czo.datasets.described: the dataset.toml loader, on a small dataset written
here and on the real benchmark data (``$CZO_DATA``, skipped when absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from czo.datasets.described import load_dataset
from czo.errors import DatasetError, MapError
from czo.io.meshes import save_off

# Names contain '_' and '-' on purpose: map file names must be parsed against known shapes.
SHAPES = {"dog-a": 6, "dog-a_b": 6, "dog-b": 5, "cat_1": 4, "cat_2": 5}

TOML = """\
name = "tiny"
meshes = "meshes/*.off"
[collections]
regex = '^([a-z]+)'
[ground_truth]
kind = "template"
files = "corres/{name}.vts"
base = 1
symmetric_files = "corres/{name}.sym.vts"
[pairs]
file = "pairs.txt"
[init_maps.given]
files = "maps/{source}_{target}.map"
base = 1
"""

# 1-based template ground truth: line k is the same point on every shape of a collection.
GT = {
    "dog-a": [1, 2, 6],
    "dog-a_b": [2, 3, 4],
    "dog-b": [5, 1, 2],
    "cat_1": [4, 1],
    "cat_2": [1, 5],
}
GT_SYM = {
    "dog-a": [6, 2, 1],
    "dog-a_b": [4, 3, 2],
    "dog-b": [2, 1, 5],
    "cat_1": [1, 4],
    "cat_2": [5, 1],
}
MAPS = {("dog-a", "dog-a_b"), ("dog-a_b", "dog-b"), ("cat_1", "cat_2")}
PAIRS = "dog-a\tdog-b\ndog-a_b\tdog-a\ncat_1\tcat_2\n\n"


def mesh_arrays(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed fan: ``n - 2`` vertices on a circle plus two apexes (``n >= 4``)."""
    ring = n - 2
    t = 2 * np.pi * np.arange(ring) / ring
    v = np.column_stack([np.cos(t), np.sin(t), np.zeros(ring)])
    v = np.vstack([v, [0, 0, 1], [0, 0, -1]])
    i = np.arange(ring)
    j = (i + 1) % ring
    faces = np.vstack(
        [
            np.column_stack([i, j, np.full(ring, ring)]),
            np.column_stack([j, i, np.full(ring, ring + 1)]),
        ]
    )
    return v, faces


def lines(values) -> str:
    return "".join(f"{v}\n" for v in values)


def make_dataset(root: Path, toml: str = TOML) -> Path:
    (root / "meshes").mkdir(parents=True)
    (root / "corres").mkdir()
    (root / "maps").mkdir()
    for name, n in SHAPES.items():
        save_off(root / "meshes" / f"{name}.off", *mesh_arrays(n))
        (root / "corres" / f"{name}.vts").write_text(lines(GT[name]))
        (root / "corres" / f"{name}.sym.vts").write_text(lines(GT_SYM[name]))
    for s, t in MAPS:
        # 1-based: vertex p of s goes to vertex (p mod n_t) + 1.
        (root / "maps" / f"{s}_{t}.map").write_text(lines(np.arange(SHAPES[s]) % SHAPES[t] + 1))
    (root / "pairs.txt").write_text(PAIRS)
    (root / "dataset.toml").write_text(toml)
    return root


@pytest.fixture
def tiny(tmp_path):
    return make_dataset(tmp_path / "tiny")


def test_loads_everything(tiny):
    ds = load_dataset(tiny)
    assert ds.name == "tiny" and ds.root == tiny
    assert ds.shape_names == sorted(SHAPES)
    assert ds.collections == {"cat": ["cat_1", "cat_2"], "dog": ["dog-a", "dog-a_b", "dog-b"]}
    assert ds.collection_of("dog-a_b") == "dog"
    assert ds.gt_kind == "template"
    assert ds.mesh_path("cat_1") == tiny / "meshes" / "cat_1.off"
    assert all(ds.n_vertices(n) == SHAPES[n] for n in SHAPES)
    mesh = ds.load_mesh("dog-b")
    assert mesh.name == "dog-b" and mesh.n_vertices == 5
    assert mesh.area == pytest.approx(1.0)
    assert ds.load_mesh("dog-b", normalize=False).area != pytest.approx(1.0)
    assert ds.pairs == [("dog-a", "dog-b"), ("dog-a_b", "dog-a"), ("cat_1", "cat_2")]
    assert ds.init_map_sets == ["given"]
    assert ds.init_edges("given") == sorted(MAPS)


def test_ground_truth_is_zero_based(tiny):
    ds = load_dataset(tiny)
    np.testing.assert_array_equal(ds.gt_ids("dog-a"), [0, 1, 5])
    np.testing.assert_array_equal(ds.gt_ids("dog-a", symmetric=True), [5, 1, 0])
    ids_a, ids_b = ds.gt_correspondence("dog-a", "dog-b")
    np.testing.assert_array_equal(ids_a, [0, 1, 5])
    np.testing.assert_array_equal(ids_b, [4, 0, 1])
    ids_a, ids_b = ds.gt_correspondence("dog-a", "dog-b", symmetric=True)
    np.testing.assert_array_equal(ids_a, [0, 1, 5])  # direct on a, mirrored on b
    np.testing.assert_array_equal(ids_b, [1, 0, 4])
    ds.validate_ground_truth()
    with pytest.raises(ValueError, match="read-only"):
        ds.gt_ids("dog-a")[0] = 3  # the cache cannot be corrupted by a caller
    with pytest.raises(DatasetError, match="different collections"):
        ds.gt_correspondence("dog-a", "cat_1")
    with pytest.raises(DatasetError, match="unknown shape 'wolf'"):
        ds.gt_ids("wolf")


def test_init_maps(tiny):
    ds = load_dataset(tiny)
    p2p = ds.init_map("given", "dog-a_b", "dog-b")
    np.testing.assert_array_equal(p2p, np.arange(6) % 5)
    with pytest.raises(DatasetError, match="unknown init-map set 'nope'"):
        ds.init_map("nope", "dog-a", "dog-b")
    with pytest.raises(FileNotFoundError, match="dog-b_dog-a.map"):
        ds.init_map("given", "dog-b", "dog-a")
    # Contents are checked against both vertex counts.
    (tiny / "maps" / "cat_1_cat_2.map").write_text(lines([1, 2, 3]))
    with pytest.raises(MapError, match=r"cat_1_cat_2\.map: 3 entries, expected 4"):
        ds.init_map("given", "cat_1", "cat_2")
    (tiny / "maps" / "cat_1_cat_2.map").write_text(lines([1, 2, 3, 6]))
    with pytest.raises(MapError, match=r"cat_1_cat_2\.map: line 4: target vertex 6 out of range"):
        ds.init_map("given", "cat_1", "cat_2")


def test_without_optional_tables(tmp_path):
    root = make_dataset(tmp_path / "d", 'name = "bare"\nmeshes = "meshes/*.off"\n')
    ds = load_dataset(root / "dataset.toml")  # the toml path works as well as the folder
    assert ds.collections == {"bare": sorted(SHAPES)}
    assert ds.gt_kind is None and ds.pairs is None and ds.init_map_sets == []
    with pytest.raises(DatasetError, match="no \\[ground_truth\\]"):
        ds.gt_ids("dog-a")


def test_stray_map_file_is_ignored_with_a_warning(tiny):
    (tiny / "maps" / "wolf_dog-a.map").write_text("1\n")
    with pytest.warns(UserWarning, match="ignored 1 file.*wolf_dog-a.map"):
        ds = load_dataset(tiny)
    assert ds.init_edges("given") == sorted(MAPS)


def test_ambiguous_map_file_name(tmp_path):
    root = make_dataset(tmp_path / "d")
    # 'dog-a_b_dog-b' would also read as (dog-a, b_dog-b) if a shape 'b_dog-b' existed.
    save_off(root / "meshes" / "dogb_dog-b.off", *mesh_arrays(4))
    save_off(root / "meshes" / "dog-a_dogb.off", *mesh_arrays(4))
    (root / "corres" / "dogb_dog-b.vts").write_text("1\n2\n3\n")
    (root / "corres" / "dog-a_dogb.vts").write_text("1\n2\n3\n")
    (root / "corres" / "dogb_dog-b.sym.vts").write_text("1\n2\n3\n")
    (root / "corres" / "dog-a_dogb.sym.vts").write_text("1\n2\n3\n")
    (root / "maps" / "dog-a_dogb_dog-b.map").write_text("1\n")
    with pytest.raises(DatasetError, match=r"dog-a_dogb_dog-b\.map is ambiguous"):
        load_dataset(root)


def edit(toml: str, old: str, new: str) -> str:
    assert old in toml
    return toml.replace(old, new)


@pytest.mark.parametrize(
    "toml, message",
    [
        ("name = \n", "invalid TOML"),
        ("colour = 1\n" + TOML, r"dataset\.toml: unknown key\(s\) \['colour'\]"),
        (edit(TOML, "base = 1\nsymmetric", "bse = 1\nsymmetric"), r"\[ground_truth\]: unknown key"),
        (edit(TOML, 'name = "tiny"\n', ""), "missing required key 'name'"),
        (edit(TOML, 'meshes = "meshes/*.off"\n', ""), "missing required key 'meshes'"),
        (edit(TOML, 'kind = "template"\n', ""), r"\[ground_truth\]: missing required key 'kind'"),
        (edit(TOML, "base = 1\nsymmetric", "symmetric"), "missing required key 'base'"),
        (edit(TOML, "base = 1\nsymmetric", 'base = "1"\nsymmetric'), "'base' must be a int"),
        (edit(TOML, "base = 1\nsymmetric", "base = true\nsymmetric"), "'base' must be a int"),
        (edit(TOML, "base = 1\nsymmetric", "base = 2\nsymmetric"), "base must be 0 or 1"),
        (edit(TOML, '"template"', '"dense"'), "kind must be one of"),
        (edit(TOML, "corres/{name}.vts", "corres/all.vts"), r"must contain \{name\}"),
        (edit(TOML, "corres/{name}.vts", "corres/{shape}.vts"), r"unknown placeholder \{shape\}"),
        (edit(TOML, "*.off", "*.obj"), r"meshes = 'meshes/\*\.obj' matches no file"),
        (edit(TOML, "meshes/*.off", "*/*.vts"), r"is not a mesh"),
        (edit(TOML, "'^([a-z]+)'", "'^[a-z]+'"), "needs a group"),
        (edit(TOML, "'^([a-z]+)'", "'^(dog)'"), "shape 'cat_1' does not match regex"),
        (edit(TOML, "'^([a-z]+)'", "'^(['"), "invalid regex"),
        (
            edit(TOML, 'file = "pairs.txt"', 'file = "nope.txt"'),
            r"pairs file not found: .*nope\.txt",
        ),
        (edit(TOML, "[pairs]\nfile", "[pairs]\nfiles"), r"\[pairs\]: unknown key"),
        (edit(TOML, "{source}_{target}.map", "{source}-x-{target}.map"), "matches no file"),
        (edit(TOML, "{source}_{target}.map", "{source}.map"), r"\{source\} and \{target\} once"),
        (edit(TOML, 'files = "maps/', 'file = "maps/'), r"\[init_maps\.given\]: unknown key"),
        (
            TOML + "[init_maps.other]\nbase = 0\n",
            r"\[init_maps\.other\]: missing required key 'files'",
        ),
        (
            edit(
                TOML,
                'symmetric_files = "corres/{name}.sym.vts"',
                'symmetric_files = "x"\nsymmetry = "y"',
            ),
            "symmetric_files or symmetry, not both",
        ),
    ],
)
def test_description_errors(tmp_path, toml, message):
    root = make_dataset(tmp_path / "d", toml)
    with pytest.raises(DatasetError, match=message):
        load_dataset(root)


def test_missing_description(tmp_path):
    with pytest.raises(DatasetError, match=r"dataset description not found: .*dataset\.toml"):
        load_dataset(tmp_path)


def test_missing_ground_truth_file(tiny):
    (tiny / "corres" / "dog-b.sym.vts").unlink()
    with pytest.raises(
        DatasetError, match=r"ground-truth file missing for shape 'dog-b': .*dog-b\.sym\.vts"
    ):
        load_dataset(tiny)


def test_ground_truth_line_counts_must_agree_within_a_collection(tiny):
    (tiny / "corres" / "dog-b.vts").write_text("1\n2\n")
    ds = load_dataset(tiny)
    np.testing.assert_array_equal(ds.gt_ids("cat_1"), [3, 0])  # other collections are fine
    with pytest.raises(DatasetError, match=r"dog-b\.vts: 2 lines, but .*dog-a\.vts has 3"):
        ds.gt_ids("dog-a")
    (tiny / "corres" / "dog-b.vts").write_text("5\n1\n2\n")
    (tiny / "corres" / "dog-a_b.sym.vts").write_text("1\n")
    with pytest.raises(DatasetError, match=r"dog-a_b\.sym\.vts: 1 lines"):
        load_dataset(tiny).validate_ground_truth()


def test_ground_truth_ids_out_of_range(tiny):
    (tiny / "corres" / "dog-b.vts").write_text("6\n1\n2\n")  # dog-b has 5 vertices
    ds = load_dataset(tiny)
    with pytest.raises(
        DatasetError, match=r"'dog-b'.*dog-b\.vts: line 1: vertex id 6 out of range \[1, 5\]"
    ):
        ds.gt_ids("dog-a")
    (tiny / "corres" / "dog-b.vts").write_text("x\n1\n2\n")
    with pytest.raises(DatasetError, match=r"dog-b\.vts: line 1"):
        load_dataset(tiny).validate_ground_truth()


@pytest.mark.parametrize(
    "pairs, message",
    [
        ("dog-a\twolf\n", r"pairs\.txt: line 1: unknown shape 'wolf'"),
        ("dog-a\tcat_1\n", "line 1: 'dog-a' and 'cat_1' are in different collections"),
        ("dog-a\tdog-b\ndog-a\n", r"line 2: expected 'source<TAB>target'"),
        # czo bench failed later with "self-loop on shape dog-a", naming no file.
        ("dog-a\tdog-b\ndog-a dog-a\n", r"pairs\.txt: line 2: pairs shape 'dog-a' with itself"),
    ],
)
def test_pair_errors(tiny, pairs, message):
    (tiny / "pairs.txt").write_text(pairs)
    with pytest.raises(DatasetError, match=message):
        load_dataset(tiny)


def test_a_binary_pairs_file_is_named(tiny):
    # It was a bare "'utf-8' codec can't decode byte 0xff" naming no file.
    (tiny / "pairs.txt").write_bytes(b"\xff\xfedog-a\tdog-b\n")
    with pytest.raises(DatasetError, match=r"pairs\.txt: not a UTF-8 text file"):
        load_dataset(tiny)


def test_pairs_separated_by_spaces(tiny):
    (tiny / "pairs.txt").write_text("dog-a dog-b\n")
    assert load_dataset(tiny).pairs == [("dog-a", "dog-b")]


def test_init_map_across_collections(tiny):
    (tiny / "maps" / "dog-a_cat_1.map").write_text(lines(range(1, 7)))
    with pytest.raises(DatasetError, match=r"dog-a_cat_1\.map maps 'dog-a' to 'cat_1'"):
        load_dataset(tiny)


# ---- landmark datasets --------------------------------------------------------------------

LANDMARK_TOML = """\
name = "marks"
meshes = "meshes/*.off"
[collections]
regex = '^([a-z]+)'
[ground_truth]
kind = "landmarks"
files = "landmarks/{name}.vts"
base = 0
names = "names.info"
symmetry = "symmetry.info"
"""


def make_landmarks(root: Path, names: str, symmetry: str, toml: str = LANDMARK_TOML) -> Path:
    make_dataset(root, toml)
    (root / "landmarks").mkdir()
    # 4 landmarks "id x y z", 0-based.
    for name in SHAPES:
        (root / "landmarks" / f"{name}.vts").write_text(
            "".join(f"{v} 0.0 0.0 0.0\n" for v in [0, 1, 2, 3])
        )
    (root / "names.info").write_text(names)
    (root / "symmetry.info").write_text(symmetry)
    return root


NAMES0 = "0: nose\n1: left ear\n2:right ear\n3: tail\n"


def test_landmark_symmetry_swaps_pairs(tmp_path):
    # Like SHREC'07: pairs, a blank line, then self-symmetric ones; no final newline.
    root = make_landmarks(tmp_path / "d", NAMES0, "1 2 \n\n0\n3")
    ds = load_dataset(root)
    assert ds.gt_kind == "landmarks"
    assert ds.landmark_names == ["nose", "left ear", "right ear", "tail"]
    np.testing.assert_array_equal(ds.gt_ids("dog-a"), [0, 1, 2, 3])
    np.testing.assert_array_equal(ds.gt_ids("dog-a", symmetric=True), [0, 2, 1, 3])
    _, ids_b = ds.gt_correspondence("dog-a", "dog-b", symmetric=True)
    np.testing.assert_array_equal(ids_b, [0, 2, 1, 3])


def test_landmark_numbering_follows_the_names_file(tmp_path):
    names1 = "1: nose\n2: left ear\n3: right ear\n4: tail\n"
    root = make_landmarks(tmp_path / "d", names1, "2 3\n1\n")
    np.testing.assert_array_equal(load_dataset(root).gt_ids("cat_1", symmetric=True), [0, 2, 1, 3])


def test_landmarks_without_names_are_numbered_from_zero(tmp_path):
    toml = edit(LANDMARK_TOML, 'names = "names.info"\n', "")
    root = make_landmarks(tmp_path / "d", NAMES0, "1 2\n", toml)
    ds = load_dataset(root)
    assert ds.landmark_names is None
    np.testing.assert_array_equal(ds.gt_ids("cat_1", symmetric=True), [0, 2, 1, 3])
    (root / "symmetry.info").write_text("1 4\n")
    with pytest.raises(DatasetError, match=r"symmetry\.info: landmark index 4 out of range"):
        load_dataset(root).gt_ids("cat_1")


@pytest.mark.parametrize(
    "names, symmetry, message",
    [
        (NAMES0, "1 2 3\n", "more than two members"),
        (NAMES0, "1 2\n2\n", "line 2: landmark 2 listed twice"),
        (NAMES0, "1 4\n", r"line 1: landmark index 4 out of range \[0, 3\]"),
        (NAMES0, "1 x\n", "expected landmark indices"),
        ("0 nose\n", "", r"names\.info: line 1: expected 'index: name'"),
        ("0: a\n2: b\n", "", "consecutive from 0 or 1"),
    ],
)
def test_landmark_file_errors(tmp_path, names, symmetry, message):
    root = make_landmarks(tmp_path / "d", names, symmetry)
    with pytest.raises(DatasetError, match=message):
        load_dataset(root)


def test_landmark_count_must_match_names(tmp_path):
    root = make_landmarks(tmp_path / "d", "0: a\n1: b\n2: c\n", "")
    with pytest.raises(DatasetError, match="4 ground-truth points, but the names file lists 3"):
        load_dataset(root).gt_ids("dog-a")


def test_missing_landmark_info_files(tmp_path):
    root = make_landmarks(tmp_path / "d", NAMES0, "")
    (root / "symmetry.info").unlink()
    with pytest.raises(DatasetError, match=r"landmark symmetry file not found: .*symmetry\.info"):
        load_dataset(root)
    (root / "names.info").unlink()
    with pytest.raises(DatasetError, match=r"landmark names file not found"):
        load_dataset(root)


def test_no_symmetric_ground_truth(tmp_path):
    toml = edit(LANDMARK_TOML, 'symmetry = "symmetry.info"\n', "")
    ds = load_dataset(make_landmarks(tmp_path / "d", NAMES0, "", toml))
    with pytest.raises(DatasetError, match="no symmetric ground truth"):
        ds.gt_ids("dog-a", symmetric=True)


# ---- real benchmark data ------------------------------------------------------------------


def real(data_dir: Path, sub: str):
    if not (data_dir / sub / "dataset.toml").is_file():
        pytest.skip(f"{data_dir / sub} has no dataset.toml")
    return load_dataset(data_dir / sub)


def test_real_tosca(data_dir):
    ds = real(data_dir, "tosca_r")
    assert len(ds.shape_names) == 76
    assert sorted(ds.collections) == [
        "cat", "centaur", "david", "dog", "horse", "michael", "victoria", "wolf"
    ]  # fmt: skip
    # The README says 285: that is `wc -l`; the file ends with an empty 285th line.
    assert len(ds.pairs) == 284
    assert ds.init_map_sets == ["WKSini_direct"]
    edges = ds.init_edges("WKSini_direct")
    assert len(edges) == 568
    assert all(ds.collection_of(s) == ds.collection_of(t) for s, t in edges)
    ds.validate_ground_truth()
    assert ds.gt_kind == "template"
    ids_a, ids_b = ds.gt_correspondence("wolf0", "wolf1", symmetric=True)
    assert ids_a.shape == ids_b.shape == (5000,)
    assert ids_a.max() < ds.n_vertices("wolf0") == 4344  # wolf is not remeshed
    p2p = ds.init_map("WKSini_direct", "cat0", "cat1")
    assert p2p.shape == (ds.n_vertices("cat0"),) and p2p.min() >= 0
    assert p2p.max() < ds.n_vertices("cat1")


def test_real_faust(data_dir):
    ds = real(data_dir, "faust_r")
    assert len(ds.shape_names) == 100 and len(ds.pairs) == 300
    assert list(ds.collections) == ["faust_r"]
    assert ds.init_map_sets == []
    ds.validate_ground_truth()
    assert ds.gt_ids("tr_reg_000").shape == (5000,)
    assert not np.array_equal(ds.gt_ids("tr_reg_000"), ds.gt_ids("tr_reg_000", symmetric=True))


def test_real_camel(data_dir):
    ds = real(data_dir, "camel_gallop")
    assert len(ds.shape_names) == 10 and ds.gt_kind is None and ds.pairs is None
    edges = ds.init_edges("given")
    assert len(edges) == 30
    s, t = edges[0]
    p2p = ds.init_map("given", s, t)  # 0-based file
    assert p2p.shape == (ds.n_vertices(s),) and p2p.max() < ds.n_vertices(t)


@pytest.mark.parametrize("cls, n_landmarks", [("fourleg", 21), ("human", 36)])
def test_real_shrec07(data_dir, cls, n_landmarks):
    ds = real(data_dir, f"shrec07/{cls}")
    assert len(ds.shape_names) == 20 and ds.gt_kind == "landmarks"
    assert len(ds.landmark_names) == n_landmarks
    ds.validate_ground_truth()
    name = ds.shape_names[0]
    ids = ds.gt_ids(name)
    assert ids.shape == (n_landmarks,)
    mirrored = ds.gt_ids(name, symmetric=True)
    assert sorted(mirrored) == sorted(ids) and not np.array_equal(mirrored, ids)
    if cls == "human":  # 0: right toe <-> 1: left toe; 10 (between the legs) is fixed
        assert mirrored[0] == ids[1] and mirrored[1] == ids[0] and mirrored[10] == ids[10]
    else:  # 2/3: left/right head-neck junction; 0 (tip of the head) is fixed
        assert mirrored[2] == ids[3] and mirrored[0] == ids[0]
    # The landmark files carry the vertex positions: they confirm the 0-based ids.
    mesh = ds.load_mesh(name, normalize=False)
    xyz = np.loadtxt(ds.root / "landmarks" / f"{name}.vts")[:, 1:]
    np.testing.assert_allclose(mesh.vertices[ids], xyz, atol=1e-5)

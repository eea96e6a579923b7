"""Initial maps: the functional map solver, the initialisers and the network runner."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from czo.datasets.synthetic import make_collection
from czo.geometry.descriptors import orientation_operators, wks
from czo.geometry.mesh import Mesh
from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.spectral import Basis, compute_basis
from czo.initial_maps.automatic import _p2p_from_features, init_automatic
from czo.initial_maps.features import ShapeFeatures, shape_features
from czo.initial_maps.fmap_solve import fmap_from_descriptors, fmap_from_features
from czo.initial_maps.landmarks import init_from_landmarks
from czo.initial_maps.network import automatic_init, init_network
from czo.initial_maps.rigid import init_rigid
from czo.maps.convert import p2p_from_fmap
from czo.maps.topology import complete_graph
from czo.sync.zoomout import zoomout
from tests.conftest import mean_error

K_BASIS = 80


@pytest.fixture(scope="module")
def coll():
    return make_collection(3, 1000, seed=1)


@pytest.fixture(scope="module")
def bases(coll) -> list[Basis]:
    return [compute_basis(m, K_BASIS, cache=False) for m in coll.meshes]


def five_landmarks(coll) -> list[np.ndarray]:
    """5 consistent landmarks per shape: farthest-point samples of the template on shape 0."""
    template = coll.template_correspondence(200)
    pick = farthest_point_sampling(coll.meshes[0].vertices[template[0]], 5, seed=0)
    return [t[pick] for t in template]


# ---- the functional map problem -------------------------------------------------------------


def _random_features(rng, k: int, d: int, d_o: int, antisymmetric: bool) -> ShapeFeatures:
    evals = np.sort(rng.uniform(0, 50, k))
    fake = Basis(evals, np.zeros((3, k)), np.ones(3))
    orient = rng.standard_normal((d_o, k, k))
    if antisymmetric:  # like real orientation operators
        orient = orient - orient.transpose(0, 2, 1)
    mult = rng.standard_normal((d_o + 1, k, k))
    mult = mult + mult.transpose(0, 2, 1)
    return ShapeFeatures(fake, rng.standard_normal((k, d)), orient, mult)


def _least_squares_fmap(fi, fj, w_lap, w_orient, w_comm, sign=1.0):
    """Stacked least-squares system of the objective, written with explicit Kronecker products."""
    k = fi.k
    d = fi.coefs.shape[1]
    eye = np.eye(k)
    scale = max(fi.basis.evals[-1], fj.basis.evals[-1])
    rows = [np.sqrt(1 / d) * np.kron(eye, fi.coefs.T)]  # vec(C A_i), row-major vec
    rhs = [np.sqrt(1 / d) * fj.coefs.ravel()]
    lap = (fi.basis.evals[None, :] - fj.basis.evals[:, None]) / scale
    rows.append(np.sqrt(w_lap) * np.diag(lap.ravel()))
    rhs.append(np.zeros(k * k))
    for w, ops_i, ops_j in (
        (w_orient, fi.orient_ops, sign * fj.orient_ops),
        (w_comm, fi.mult_ops, fj.mult_ops),
    ):
        for oi, oj in zip(ops_i, ops_j, strict=True):
            rows.append(np.sqrt(w / len(ops_i)) * (np.kron(eye, oi.T) - np.kron(oj, eye)))
            rhs.append(np.zeros(k * k))
    sol = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return sol.reshape(k, k)


@pytest.mark.parametrize(
    ("solver", "cg_rtol", "rtol"),
    # CG to the default stop (a relative residual of 1e-7), and far below it, which checks
    # its operator and preconditioner exactly.
    [("cg", None, 1e-5), ("cg", 1e-13, 1e-7), ("cholesky", None, 1e-7)],
)
@pytest.mark.parametrize("antisymmetric", [True, False])
def test_fmap_solvers_match_explicit_least_squares(
    solver, cg_rtol, rtol, antisymmetric, monkeypatch
):
    if cg_rtol is not None:
        monkeypatch.setattr("czo.initial_maps.fmap_solve._CG_RTOL", cg_rtol)
    rng = np.random.default_rng(0)
    fi = _random_features(rng, 7, 9, 3, antisymmetric)
    fj = _random_features(rng, 7, 9, 3, antisymmetric)
    for w_orient, w_comm, orientation in ((0.2, 0.1, "direct"), (0.3, 0.0, "reversing")):
        sign = 1.0 if orientation == "direct" else -1.0
        expected = _least_squares_fmap(fi, fj, 0.05, w_orient, w_comm, sign)
        got = fmap_from_features(
            fi,
            fj,
            w_lap=0.05,
            w_orient=w_orient,
            w_comm=w_comm,
            orientation=orientation,
            solver=solver,
        )
        np.testing.assert_allclose(got, expected, rtol=rtol, atol=1e-2 * rtol)
    # Without operator terms the rows decouple.
    np.testing.assert_allclose(
        fmap_from_features(fi, fj, w_lap=0.05, w_orient=0.0, w_comm=0.0),
        _least_squares_fmap(fi, fj, 0.05, 0.0, 0.0),
        rtol=1e-8,
        atol=1e-10,
    )


def test_fmap_from_descriptors_checks_inputs(coll, bases):
    desc = wks(bases[0], 10)
    with pytest.raises(ValueError, match="desc_j"):
        fmap_from_descriptors(bases[0], bases[1], desc, desc)
    with pytest.raises(ValueError, match="eigenpairs"):
        fmap_from_descriptors(bases[0], bases[0], desc, desc, k=K_BASIS + 1)
    with pytest.raises(ValueError, match="orientation"):
        fmap_from_descriptors(bases[0], bases[0], desc, desc, orientation="mirror")


def test_fmap_from_descriptors_on_permuted_copy_is_a_permutation(coll, bases):
    mesh, basis = coll.meshes[0], bases[0]
    perm = np.random.default_rng(2).permutation(mesh.n_vertices)
    inv = np.argsort(perm)  # vertex p of the original is vertex inv[p] of the copy
    copy = Mesh(mesh.vertices[perm], inv[mesh.faces])
    basis_c = compute_basis(copy, K_BASIS, cache=False)
    desc, desc_c = wks(basis, 100), wks(basis_c, 100)
    ops = orientation_operators(mesh, basis, desc[:, ::4], k=50)
    ops_c = orientation_operators(copy, basis_c, desc_c[:, ::4], k=50)
    # C_ij carries functions original -> copy, so it gives T_ji : copy -> original.
    fmap_ij = fmap_from_descriptors(basis, basis_c, desc, desc_c, orient_ops=(ops, ops_c))
    assert fmap_ij.shape == (50, 50)
    # Eigenvectors agree up to sign: C is (nearly) the diagonal sign matrix.
    signs = np.sign(
        np.sum(basis_c.evecs[:, :50] * basis.evecs[perm, :50] * basis.mass[perm, None], 0)
    )
    np.testing.assert_allclose(np.diag(fmap_ij)[:20], signs[:20], atol=0.05)
    p2p_ji = p2p_from_fmap(fmap_ij, basis.evecs[:, :50], basis_c.evecs[:, :50])
    np.testing.assert_array_equal(p2p_ji, perm)
    np.testing.assert_array_equal(init_automatic(mesh, copy, basis, basis_c), inv)


def test_orientation_term_tells_mirror_images_apart(coll, bases):
    # The mirror image (faces reversed, normals outward) is reached only by an
    # orientation-reversing map; the shape has no intrinsic symmetry.
    mesh, basis = coll.meshes[0], bases[0]
    mirror = Mesh(mesh.vertices * np.array([1.0, -1.0, 1.0]), mesh.faces[:, ::-1].copy())
    basis_m = compute_basis(mirror, K_BASIS, cache=False)
    feat, feat_m = shape_features(mesh, basis), shape_features(mirror, basis_m)
    identity = np.arange(mesh.n_vertices)
    correct = {}
    for orientation in ("reversing", "direct"):
        fmap_mi = fmap_from_features(feat_m, feat, orientation=orientation)
        p2p_im = p2p_from_fmap(fmap_mi, feat_m.basis.evecs, feat.basis.evecs)
        correct[orientation] = np.mean(p2p_im == identity)
    assert correct["reversing"] > 0.99
    assert correct["direct"] < 0.2


# ---- initialisers on the generated collection -------------------------------------------------


def test_init_automatic_is_accurate(coll, bases):
    for i, j in [(0, 1), (2, 0)]:
        p2p = init_automatic(coll.meshes[i], coll.meshes[j], bases[i], bases[j])
        assert p2p.shape == (coll.meshes[i].n_vertices,) and p2p.dtype == np.int64
        # Total area 1: the shapes are about 0.95 long; an edge is about 0.035.
        assert mean_error(coll, i, j, p2p) < 0.04


def test_init_from_five_landmarks_close_to_zoomout_from_truth(coll, bases):
    landmarks = five_landmarks(coll)
    for i, j in [(0, 1), (1, 2)]:
        mi, mj = coll.meshes[i], coll.meshes[j]
        p2p = init_from_landmarks(mi, mj, bases[i], bases[j], landmarks[i], landmarks[j])
        best = zoomout(
            coll.ground_truth(i, j),
            bases[i],
            bases[j],
            k_final=K_BASIS,
            vertices_i=mi.vertices,
            vertices_j=mj.vertices,
        ).p2p_ij
        assert mean_error(coll, i, j, p2p) <= 2.0 * mean_error(coll, i, j, best)


def test_init_from_landmarks_checks_lengths(coll, bases):
    with pytest.raises(ValueError, match="length"):
        init_from_landmarks(
            coll.meshes[0], coll.meshes[1], bases[0], bases[1], np.arange(5), np.arange(4)
        )


def _moved_copy(mesh: Mesh, degrees: float, scale: float = 1.0):
    perm = np.random.default_rng(4).permutation(mesh.n_vertices)
    inv = np.argsort(perm)
    rot = Rotation.from_euler("xyz", [degrees, -0.6 * degrees, 0.4 * degrees], degrees=True)
    moved = scale * rot.apply(mesh.vertices[perm]) + np.array([0.3, -0.2, 0.5])
    return Mesh(moved, inv[mesh.faces]), inv


def test_init_rigid_recovers_rotated_permuted_copy(coll):
    mesh = coll.meshes[1]
    copy, inv = _moved_copy(mesh, 20.0)
    np.testing.assert_array_equal(init_rigid(mesh, copy), inv)
    scaled, inv = _moved_copy(mesh, 15.0, scale=1.3)
    np.testing.assert_array_equal(init_rigid(mesh, scaled, scale=True), inv)


# ---- networks -------------------------------------------------------------------------------


def test_init_network_matches_its_parts(coll, bases):
    edges = complete_graph(3)
    with ThreadPoolExecutor(2) as pool:
        maps = init_network(coll.meshes, bases, edges, executor=pool)
    assert sorted(maps) == edges
    auto = automatic_init(coll.meshes, bases, edges)
    for i, j in edges:
        np.testing.assert_array_equal(maps[(i, j)], auto.maps[(i, j)])
        assert mean_error(coll, i, j, maps[(i, j)]) < 0.04
    # One hypothesis: the map of the single descriptor problem per edge, nothing chosen.
    single = automatic_init(coll.meshes, bases, edges, hypotheses=("fmap",))
    feats = [shape_features(m, b) for m, b in zip(coll.meshes, bases, strict=True)]
    for i, j in edges:
        expected = _p2p_from_features(feats[i], feats[j], 1)
        np.testing.assert_array_equal(single.maps[(i, j)], expected)
    assert single.chosen_counts() == {
        "fmap": len(edges),
        "transpose": 0,
        "extremities": 0,
        "rigid": 0,
    }
    assert not single.overruled
    landmarks = five_landmarks(coll)
    by_landmarks = init_network(coll.meshes, bases, [(1, 2)], "landmarks", landmarks)
    expected = init_from_landmarks(
        coll.meshes[1], coll.meshes[2], bases[1], bases[2], landmarks[1], landmarks[2]
    )
    np.testing.assert_array_equal(by_landmarks[(1, 2)], expected)
    copy, inv = _moved_copy(coll.meshes[0], 20.0)
    rigid = init_network([coll.meshes[0], copy], [], [(0, 1)], "rigid")
    np.testing.assert_array_equal(rigid[(0, 1)], inv)


def test_landmarks_on_some_shapes_fix_their_edges_and_leave_the_rest_automatic(coll, bases):
    # Shapes 0 and 1 have landmarks, shape 2 has none: the edges between 0 and 1 get exactly
    # the landmark maps (their only candidate), every edge touching 2 the automatic
    # hypotheses of the same problem, and the network chooses among them.
    edges = complete_graph(3)
    lms = five_landmarks(coll)
    partial = [lms[0], lms[1], None]
    auto = automatic_init(coll.meshes, bases, edges, landmarks=partial)
    plain = automatic_init(coll.meshes, bases, edges)
    for i, j in [(0, 1), (1, 0)]:
        expected = init_from_landmarks(
            coll.meshes[i], coll.meshes[j], bases[i], bases[j], lms[i], lms[j]
        )
        assert auto.names[(i, j)] == ("landmarks",) and auto.choice[(i, j)] == 0
        np.testing.assert_array_equal(auto.maps[(i, j)], expected)
        assert auto.costs[(i, j)].shape == (1,) and np.isfinite(auto.costs[(i, j)]).all()
    for e in [e for e in edges if 2 in e]:
        assert auto.names[e][:2] == ("fmap", "transpose")
        for got, ref in zip(auto.candidates[e], plain.candidates[e], strict=True):
            np.testing.assert_array_equal(got, ref)
        np.testing.assert_array_equal(auto.costs[e], plain.costs[e])
    assert auto.chosen_counts()["landmarks"] == 2
    assert sum(auto.chosen_counts().values()) == len(edges)
    for i, j in edges:
        assert mean_error(coll, i, j, auto.maps[(i, j)]) < 0.04
    via_network = init_network(coll.meshes, bases, edges, "landmarks", partial)
    for e in edges:
        np.testing.assert_array_equal(via_network[e], auto.maps[e])
    with pytest.raises(ValueError, match="no shape has landmarks"):
        init_network(coll.meshes, bases, edges, "landmarks", [None, None, None])
    with pytest.raises(ValueError, match="differ in length"):
        init_network(coll.meshes, bases, edges, "landmarks", [lms[0], lms[1][:4], None])


def test_init_network_checks_inputs(coll, bases):
    with pytest.raises(ValueError, match="method"):
        init_network(coll.meshes, bases, [(0, 1)], method="bim")
    with pytest.raises(ValueError, match="landmark"):
        init_network(coll.meshes, bases, [(0, 1)], method="landmarks")
    with pytest.raises(ValueError, match=r"\(0, 3\)"):
        init_network(coll.meshes, bases, [(0, 3)])

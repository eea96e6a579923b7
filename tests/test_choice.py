import numpy as np
import pytest

from czo.datasets.synthetic import make_collection
from czo.geometry.mesh import Mesh
from czo.geometry.shape import prepare_shapes
from czo.maps.network import MapNetwork
from czo.methods import make_method
from czo.sync.choice import (
    ISO_THRESHOLD,
    AutoConsistentZoomOut,
    choose_method,
    spectral_dispersion,
)
from czo.sync.consistent import ConsistentZoomOut
from tests.conftest import icosphere

SCHEDULE = {"k_init": 10, "k_final": 20, "step": 5}


def test_dispersion_of_scaled_and_equal_spectra():
    a = np.concatenate([[0.0], np.arange(1.0, 80.0)])
    # Every eigenvalue 10 % larger: |log 1.1| for each, whatever the count compared.
    assert spectral_dispersion(a, 1.1 * a) == pytest.approx(np.log(1.1), rel=1e-12)
    assert spectral_dispersion(a, a) == 0.0
    b = a.copy()
    b[1:11] *= 2.0  # 10 of 60 compared eigenvalues off: the median ignores them
    assert spectral_dispersion(a, b) == 0.0
    assert spectral_dispersion(a[:5], 1.1 * a) == pytest.approx(np.log(1.1))  # 4 compared
    with pytest.raises(ValueError, match="two eigenvalues"):
        spectral_dispersion(a[:1], a)
    with pytest.raises(ValueError, match="positive"):
        spectral_dispersion(a, -a)


@pytest.fixture(scope="module")
def poses():
    coll = make_collection(4, 700, seed=3)
    shapes = prepare_shapes(coll.meshes, 30, n_samples=300, cache=False)
    maps = {(i, j): coll.noisy_map(i, j, 0.05, np.random.default_rng([i, j]))
            for i in range(4) for j in range(4) if i != j}  # fmt: skip
    return shapes, MapNetwork.from_shapes(shapes, maps)


def test_poses_of_one_surface_choose_czo_iso(poses):
    shapes, net = poses
    choice = choose_method(shapes, net)
    assert choice.method == "czo-iso" and choice.n_pairs == 6
    assert choice.dispersion < 0.2 * ISO_THRESHOLD
    assert "near-isometric" in choice.reason


def test_sphere_and_ellipsoids_choose_czo():
    # A sphere and ellipsoids: the same topology, far from isometric once area-normalised.
    s = icosphere(3)
    meshes = [s] + [
        Mesh(s.vertices * np.array([f, 1.0, 1.0]), s.faces, name=f"ellipsoid{f}")
        for f in (2.0, 3.0)
    ]
    shapes = prepare_shapes(meshes, 30, n_samples=None, cache=False)
    ident = np.arange(s.n_vertices)
    net = MapNetwork.from_shapes(shapes, {(0, 1): ident, (1, 2): ident})
    choice = choose_method(shapes, net)
    assert choice.method == "czo" and choice.n_pairs == 2
    assert choice.dispersion > 1.5 * ISO_THRESHOLD
    assert "far from isometric" in choice.reason


def test_auto_runs_exactly_the_chosen_method(poses):
    shapes, net = poses
    for threshold, iso in ((ISO_THRESHOLD, True), (0.0, False)):
        auto = make_method("auto", iso_threshold=threshold, **SCHEDULE)
        got = auto.fit(shapes, net)
        ref = ConsistentZoomOut(iso=iso, **SCHEDULE).fit(shapes, net)
        for a, b in zip(got.embeddings, ref.embeddings, strict=True):
            np.testing.assert_array_equal(a, b)
        assert got.params["iso"] is iso
        assert got.params["method_choice"]["method"] == ("czo-iso" if iso else "czo")
        assert auto.get_params()["iso_threshold"] == threshold


def test_auto_checks_its_parameters():
    with pytest.raises(ValueError, match="iso_threshold"):
        AutoConsistentZoomOut(iso_threshold=-1.0)
    with pytest.raises(ValueError, match="weighting"):
        AutoConsistentZoomOut(weighting="majority")
    with pytest.raises(TypeError, match="no parameter 'iso'"):
        make_method("auto", iso=True)
    with pytest.raises(TypeError, match="chooses iso"):
        AutoConsistentZoomOut(iso=True)


def test_auto_has_consistent_zoomouts_parameters_and_defaults():
    ref = ConsistentZoomOut(latent_fraction=0.8).get_params()
    got = AutoConsistentZoomOut(latent_fraction=0.8).get_params()
    assert got.pop("iso_threshold") == ISO_THRESHOLD
    assert got.pop("orthonormalize") is None
    del ref["iso"], ref["orthonormalize"]
    assert got == ref

"""Shared test helpers: generated meshes, map errors, the czo command in a subprocess, and the
real-data folder when present.

Markers (registered in ``pyproject.toml``; ``make test-fast`` deselects both):

* ``slow``: end-to-end runs (the ``czo`` command in subprocesses, the demo, the README
  example, the benchmark, large solvers);
* ``real_data``: every test that uses the :func:`data_dir` fixture gets it automatically.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from czo.datasets.synthetic import SyntheticCollection
from czo.geometry.mesh import Mesh, normalize_area


def sphere_mesh(n: int = 5000, seed: int | None = None) -> Mesh:
    """Unit-area sphere from a Fibonacci point set (optionally jittered), convex hull faces."""
    t = np.arange(n) + 0.5
    z = 1 - 2 * t / n
    phi = np.pi * (1 + 5**0.5) * t
    r = np.sqrt(1 - z**2)
    pts = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    if seed is not None:
        pts += 0.2 / np.sqrt(n) * np.random.default_rng(seed).standard_normal(pts.shape)
        pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    faces = ConvexHull(pts).simplices
    # Orient outward: the normal must point away from the origin.
    v0, v1, v2 = (pts[faces[:, c]] for c in range(3))
    flip = np.einsum("ij,ij->i", np.cross(v1 - v0, v2 - v0), v0) < 0
    faces[flip] = faces[flip][:, ::-1]
    return normalize_area(Mesh(pts, faces.astype(np.int64), name=f"sphere{n}"))


def icosphere(subdivisions: int = 4, radius: float = 1.0, name: str = "sphere") -> Mesh:
    """Subdivided icosahedron of ``radius`` (not area-normalised): exact symmetries."""
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Mesh(np.asarray(ico.vertices, float), np.asarray(ico.faces, np.int64), name=name)


def mean_error(coll: SyntheticCollection, i: int, j: int, p2p_ij: np.ndarray) -> float:
    """Mean Euclidean distance on ``S_j`` between the images of ``p2p_ij : S_i -> S_j``
    (length ``n_i``) and the true images (unit-area shapes)."""
    v = coll.meshes[j].vertices
    return float(np.linalg.norm(v[p2p_ij] - v[coll.ground_truth(i, j)], axis=1).mean())


def run_python(*args: object, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python ARGS`` in a subprocess with one BLAS thread; stdout and stderr as text."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout
    )


def run_czo(*args: object, timeout: float = 300) -> subprocess.CompletedProcess:
    """The ``czo`` command, ``python -m czo.cli ARGS``, in a subprocess (:func:`run_python`)."""
    return run_python("-m", "czo.cli", *args, timeout=timeout)


def assert_clean_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    """Exit status 1 and, warnings aside, one line ``czo: error: ...`` naming every needle;
    no traceback."""
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if not ln.startswith("czo: warning: ")]
    assert proc.returncode == 1, proc.stderr
    assert len(errors) == 1 and errors[0].startswith("czo: error: "), proc.stderr
    for needle in needles:
        assert needle in errors[0], errors[0]


@pytest.fixture(scope="session")
def sphere() -> Mesh:
    return sphere_mesh(5000)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The real benchmark data (``$CZO_DATA``); tests using it skip when it is absent."""
    root = os.environ.get("CZO_DATA")
    if not root:
        pytest.skip("CZO_DATA is not set: real-data tests skipped")
    path = Path(root)
    if not path.is_dir():
        pytest.skip(f"CZO_DATA={root} is not a folder: real-data tests skipped")
    return path


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Eigenbasis cache in a temporary folder unless the caller chose one."""
    if "CZO_CACHE" not in os.environ:
        os.environ["CZO_CACHE"] = str(tmp_path_factory.mktemp("czo_cache"))
    yield


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test that needs the real data (through :func:`data_dir`) ``real_data``."""
    for item in items:
        if "data_dir" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.real_data)

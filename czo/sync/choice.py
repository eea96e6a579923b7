"""``method="auto"``: CZO-iso where the shapes are near-isometric, CZO where they are not.

CZO-iso's step (1) replaces each pair of functional maps by one map and its transpose,
``C_ji = C_ij^T``.  With the consistency ``C_ji = C_ij^-1`` that makes every map orthogonal:
right for near-isometries (an isometry commutes with the Laplacian and preserves area),
biased for different models of one kind, where the true maps stretch areas and mix
frequencies.  Isometric shapes have the same Laplace–Beltrami spectrum, so the spread of
the spectra across the network's edges measures how far the collection is from that
assumption, before any map is refined and independently of how good the initial maps are:

``dispersion(S_i, S_j) = median_l |log lambda_l(S_i) - log lambda_l(S_j)|``,
``l = 1 .. 60`` (unit-area shapes, :func:`czo.geometry.shape.prepare_shapes`; ``lambda_0 = 0``
left out), and the collection's dispersion is the median over the network's pairs.

Measured (docs/benchmarks.md, "Choosing the method"): 0.007–0.021 on the TOSCA_r classes,
0.012 on camel_gallop, 0.025 on FAUST_r (different people), 0.040 on SHREC'07 human (different
people and proportions; CZO-iso error 44.8 vs CZO 56.9 × 10⁻³) and 0.066 on SHREC'07 fourleg
(different animals; CZO 142.8 vs CZO-iso 158.6).  :data:`ISO_THRESHOLD` lies between the last
two (their geometric mean, rounded).  The cost is one pass over the eigenvalues.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from czo.geometry.shape import Shape
from czo.maps.network import MapNetwork, check_fit_inputs
from czo.parallel import blas_threads, runner_for
from czo.sync.consistent import ConsistentZoomOut
from czo.sync.result import CZOResult

__all__ = [
    "ISO_THRESHOLD",
    "N_EIGENVALUES",
    "MethodChoice",
    "spectral_dispersion",
    "choose_method",
    "AutoConsistentZoomOut",
]

ISO_THRESHOLD = 0.05
"""Largest collection dispersion for which ``"auto"`` picks CZO-iso (module docstring)."""

N_EIGENVALUES = 60
"""Eigenvalues compared per pair (fewer when the bases have fewer)."""


def spectral_dispersion(evals_i: np.ndarray, evals_j: np.ndarray, n: int = N_EIGENVALUES) -> float:
    """``median_l |log lambda_l(S_i) - log lambda_l(S_j)|`` over ``l = 1 .. n``.

    Parameters
    ----------
    evals_i, evals_j : ``(k_i,)``, ``(k_j,)`` ascending Laplace–Beltrami eigenvalues of two
        unit-area shapes, ``lambda_0 = 0`` first.
    n : eigenvalues compared (at most ``min(k_i, k_j) - 1``).

    Returns
    -------
    0 for equal spectra; ``0.05`` means the eigenvalues of one shape are typically 5 % off
    those of the other.

    Raises
    ------
    ValueError
        Fewer than two eigenvalues, or a non-positive eigenvalue past ``lambda_0``.
    """
    n = min(n, len(evals_i) - 1, len(evals_j) - 1)
    if n < 1:
        raise ValueError("spectral_dispersion needs at least two eigenvalues per shape")
    a = np.asarray(evals_i[1 : n + 1], dtype=np.float64)
    b = np.asarray(evals_j[1 : n + 1], dtype=np.float64)
    if not (np.all(a > 0) and np.all(b > 0)):
        raise ValueError("spectral_dispersion: eigenvalues past the first must be positive")
    return float(np.median(np.abs(np.log(a) - np.log(b))))


@dataclass(frozen=True)
class MethodChoice:
    """What ``method="auto"`` chose, and why.

    Attributes
    ----------
    method : ``"czo-iso"`` or ``"czo"``.
    dispersion : median spectral dispersion over the network's shape pairs.
    threshold : the threshold it was compared with (:data:`ISO_THRESHOLD`).
    n_pairs : shape pairs it was measured on.
    """

    method: str
    dispersion: float
    threshold: float
    n_pairs: int

    @property
    def reason(self) -> str:
        """One line for the summary, e.g. ``"spectral dispersion 0.021 <= 0.05: ..."``."""
        if self.method == "czo-iso":
            return (
                f"spectral dispersion {self.dispersion:.3f} <= {self.threshold:g} over "
                f"{self.n_pairs} pairs: near-isometric shapes"
            )
        return (
            f"spectral dispersion {self.dispersion:.3f} > {self.threshold:g} over "
            f"{self.n_pairs} pairs: shapes far from isometric, CZO-iso's orthogonal maps "
            "would be biased"
        )


def choose_method(
    shapes: Sequence[Shape], network: MapNetwork, threshold: float = ISO_THRESHOLD
) -> MethodChoice:
    """Pick CZO-iso or CZO for ``network`` by the spectral dispersion of its pairs.

    Parameters
    ----------
    shapes : the network's shapes (unit area, as :func:`czo.geometry.shape.prepare_shapes`
        makes them).
    network : its edges; each unordered pair is measured once, so the cost is linear in
        the edges.
    threshold : largest dispersion that picks CZO-iso.

    Examples
    --------
    >>> from czo.datasets.synthetic import make_collection
    >>> from czo.geometry.shape import prepare_shapes
    >>> coll = make_collection(3, 600, seed=0)
    >>> shapes = prepare_shapes(coll.meshes, 30, cache=False)
    >>> net = MapNetwork.from_shapes(shapes, {(0, 1): coll.ground_truth(0, 1),
    ...                                      (1, 2): coll.ground_truth(1, 2)})
    >>> choose_method(shapes, net).method
    'czo-iso'
    """
    pairs = sorted({(min(i, j), max(i, j)) for i, j in network.edges})
    if not pairs:
        raise ValueError("choose_method: the network has no edges")
    d = [spectral_dispersion(shapes[i].basis.evals, shapes[j].basis.evals) for i, j in pairs]
    value = float(np.median(d))
    method = "czo-iso" if value <= threshold else "czo"
    return MethodChoice(method, value, float(threshold), len(pairs))


class AutoConsistentZoomOut:
    """:class:`~czo.sync.consistent.ConsistentZoomOut` with ``iso`` chosen from the data.

    ``fit`` measures the collection (:func:`choose_method`) and runs CZO-iso or CZO with
    the other parameters unchanged; the result's ``params`` say which (``"iso"``) and why
    (``"method_choice"``: :class:`MethodChoice` as a dict).  Parameters are those of
    :class:`~czo.sync.consistent.ConsistentZoomOut` without ``iso``, plus ``iso_threshold``.

    Examples
    --------
    >>> from czo.datasets.synthetic import make_collection
    >>> from czo.geometry.shape import prepare_shapes
    >>> coll = make_collection(3, 600, seed=0)
    >>> shapes = prepare_shapes(coll.meshes, 30, cache=False)
    >>> net = MapNetwork.from_shapes(shapes, {(0, 1): coll.ground_truth(0, 1),
    ...                                      (1, 2): coll.ground_truth(1, 2)})
    >>> res = AutoConsistentZoomOut(k_final=30).fit(shapes, net)
    >>> res.params["method_choice"]["method"], res.params["iso"]
    ('czo-iso', True)
    """

    def __init__(self, *, iso_threshold: float = ISO_THRESHOLD, **params) -> None:
        if not (np.isfinite(iso_threshold) and iso_threshold >= 0):
            raise ValueError(f"iso_threshold must be a finite number >= 0, got {iso_threshold}")
        if "iso" in params:
            raise TypeError("AutoConsistentZoomOut chooses iso itself: do not pass it")
        self.iso_threshold = iso_threshold
        self._params = params
        # Checks every parameter now (names included), as the estimator it will build would.
        self._template = ConsistentZoomOut(iso=True, **params)
        self.choice: MethodChoice | None = None

    def get_params(self) -> dict:
        """Constructor parameters (without ``executor`` and ``progress``)."""
        out = self._template.get_params()
        del out["iso"]
        # Resolved by the chosen iso at fit time (None: on for CZO-iso, off for CZO).
        out["orthonormalize"] = self._params.get("orthonormalize")
        return {**out, "iso_threshold": self.iso_threshold}

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> CZOResult:
        """Choose the method (kept in ``self.choice``), then refine ``network``.

        Returns
        -------
        The :class:`~czo.sync.result.CZOResult` of the chosen method; its ``params`` hold
        ``"method_choice"``.
        """
        check_fit_inputs(
            shapes, network, self._template.k_final, type(self).__name__, connected=True
        )
        self.choice = choose_method(shapes, network, self.iso_threshold)
        est = ConsistentZoomOut(iso=self.choice.method == "czo-iso", **self._params)
        # The inputs are checked: run the iterations as ConsistentZoomOut.fit does, without
        # checking them a second time (0.15 s on camel_gallop).
        with blas_threads(1), runner_for(est.executor) as run:
            result = est._iterate(shapes, network, run)
        result.params = {**result.params, "method_choice": asdict(self.choice)}
        return result


def _auto_signature() -> inspect.Signature:
    """ConsistentZoomOut's signature without ``iso``, plus ``iso_threshold``: the parameters
    and defaults are written once, and ``inspect`` (``make_method``, ``help``) sees them."""
    sig = inspect.signature(ConsistentZoomOut.__init__)
    kept = [p for p in sig.parameters.values() if p.name != "iso"]
    threshold = inspect.Parameter(
        "iso_threshold", inspect.Parameter.KEYWORD_ONLY, default=ISO_THRESHOLD, annotation="float"
    )
    return sig.replace(parameters=[kept[0], threshold, *kept[1:]])


AutoConsistentZoomOut.__init__.__signature__ = _auto_signature()

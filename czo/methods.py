"""Every refinement method by name, behind one constructor: :func:`make_method`.

======================  ==============================================  ====================
name                    estimator                                       ignores
======================  ==============================================  ====================
``"zoomout"``           :class:`czo.baselines.ZoomOutNetwork`           ``seed``
``"icp"``               :class:`czo.baselines.SpectralICP`,             ``k_init``, ``step``,
                        ``k = k_final`` unless ``k`` is given           ``seed``
``"czo"``               :class:`czo.sync.consistent.ConsistentZoomOut`,
                        ``iso=False``
``"czo-iso"``           :class:`czo.sync.consistent.ConsistentZoomOut`,
                        ``iso=True`` (orthonormalised latent bases)
``"auto"``              :class:`czo.sync.choice.AutoConsistentZoomOut`:
                        ``"czo-iso"`` or ``"czo"``, chosen by the
                        spectral dispersion of the collection
``"czo-iso-literal"``   :class:`czo.sync.consistent.ConsistentZoomOut`,
                        ``iso=True, orthonormalize=False,``
                        ``latent_truncation="canonical",``
                        ``dense_last=False, final_iterations=0,``
                        ``sample_maps="nearest"``
                        (Algorithm 1 as printed)
``"fn"``                :class:`czo.baselines.FunctionalMapNetwork`     ``k_init``,
                        (fixed ``k``, default 30)                       ``k_final``, ``step``,
                                                                        ``seed``
``"icsm"``              :class:`czo.baselines.ICSM` (fixed ``k``,       ``k_init``,
                        default 30)                                     ``k_final``, ``step``
``"fn+zoomout"``        :class:`czo.baselines.FNZoomOut`                ``seed``
``"icsm+zoomout"``      :class:`czo.baselines.ICSMZoomOut`
======================  ==============================================  ====================

The common parameters ``k_init``, ``k_final``, ``step``, ``executor`` and ``seed`` are
accepted by every name, so one set of settings can build every method of a comparison; a
method drops those it has no use for (column "ignores": the fixed-``k`` methods FN and ICSM
ignore the schedule, ZoomOut, ICP and FN have no randomness).  Any other parameter goes to
the estimator's constructor if it takes it (e.g. ``n_iter`` for ``"icp"``, ``k`` for
``"fn"``), else :class:`TypeError`.

Every estimator has ``fit(shapes, network)`` returning a :class:`czo.maps.result.MapResult`:
``.p2p(i, j)`` (dense int ``(n_i,)`` map ``S_i -> S_j``), ``.seconds`` (``{stage: seconds}``),
``.params`` and the arrays of its result file.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any, Protocol

from czo.baselines import (
    ICSM,
    FNZoomOut,
    FunctionalMapNetwork,
    ICSMZoomOut,
    SpectralICP,
    ZoomOutNetwork,
)
from czo.geometry.shape import Shape
from czo.maps.network import MapNetwork
from czo.maps.result import MapResult
from czo.sync.choice import AutoConsistentZoomOut
from czo.sync.consistent import ConsistentZoomOut

__all__ = [
    "COMMON_PARAMS",
    "METHODS",
    "SYNC_METHODS",
    "MethodSpec",
    "Method",
    "make_method",
    "refine",
]

COMMON_PARAMS = frozenset({"k_init", "k_final", "step", "executor", "seed"})


class Method(Protocol):
    """What :func:`make_method` returns."""

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> MapResult: ...

    def get_params(self) -> dict: ...


@dataclass(frozen=True)
class MethodSpec:
    """How a name builds its estimator.

    Attributes
    ----------
    cls : the estimator class.
    fixed : constructor arguments the name sets (cannot be passed).
    ignores : common parameters (:data:`COMMON_PARAMS`) the method drops.
    renames : ``{given: constructor name}`` applied when the constructor name is not given.
    description : one line for listings.
    """

    cls: type
    fixed: Mapping[str, Any] = field(default_factory=dict)
    ignores: frozenset[str] = frozenset()
    renames: Mapping[str, str] = field(default_factory=dict)
    description: str = ""

    def accepted(self) -> list[str]:
        """Constructor parameters that may be passed (the fixed ones excluded)."""
        sig = inspect.signature(self.cls.__init__).parameters
        return [p for p in sig if p != "self" and p not in self.fixed]


METHODS: dict[str, MethodSpec] = {
    "zoomout": MethodSpec(
        ZoomOutNetwork, ignores=frozenset({"seed"}), description="ZoomOut on every edge"
    ),
    "icp": MethodSpec(
        SpectralICP,
        ignores=frozenset({"k_init", "step", "seed"}),
        renames={"k_final": "k"},
        description="functional-map ICP at k = k_final on every edge",
    ),
    "czo": MethodSpec(ConsistentZoomOut, fixed={"iso": False}, description="Consistent ZoomOut"),
    "czo-iso": MethodSpec(
        ConsistentZoomOut, fixed={"iso": True}, description="Consistent ZoomOut-iso"
    ),
    "auto": MethodSpec(
        AutoConsistentZoomOut,
        description="Consistent ZoomOut-iso on near-isometric collections, Consistent ZoomOut "
        "on others (spectral dispersion of the shapes, czo.sync.choice)",
    ),
    "czo-iso-literal": MethodSpec(
        ConsistentZoomOut,
        fixed={
            "iso": True,
            "orthonormalize": False,
            "latent_truncation": "canonical",
            "dense_last": False,
            "final_iterations": 0,
            "sample_maps": "nearest",
        },
        description="Consistent ZoomOut-iso exactly as Algorithm 1 and Appendix D read "
        "literally (no orthonormalisation, first 0.9 k columns of the full CCLB, "
        "nearest-neighbour maps)",
    ),
    "fn": MethodSpec(
        FunctionalMapNetwork,
        ignores=frozenset({"k_init", "k_final", "step", "seed"}),
        description="functional map network (FN) synchronisation at fixed k",
    ),
    "icsm": MethodSpec(
        ICSM,
        ignores=frozenset({"k_init", "k_final", "step"}),
        description="ICSM re-routing along consistent paths at fixed k",
    ),
    "fn+zoomout": MethodSpec(
        FNZoomOut, ignores=frozenset({"seed"}), description="FN, then ZoomOut on every edge"
    ),
    "icsm+zoomout": MethodSpec(ICSMZoomOut, description="ICSM, then ZoomOut on every edge"),
}


def make_method(name: str, **params: Any) -> Method:
    """Build the estimator called ``name`` (see the module table).

    Parameters
    ----------
    name : one of ``METHODS``.
    **params : common parameters (``k_init``, ``k_final``, ``step``, ``executor``, ``seed``;
        dropped where the method ignores them) and any other constructor argument of the
        estimator.

    Returns
    -------
    An unfitted estimator: ``make_method(name, ...).fit(shapes, network).p2p(i, j)``.

    Raises
    ------
    ValueError
        Unknown ``name`` (the message lists the valid ones), or a parameter the name fixes
        (e.g. ``iso`` for ``"czo"``).
    TypeError
        A parameter that is neither common nor taken by the estimator.
    """
    spec = METHODS.get(name)
    if spec is None:
        raise ValueError(f"unknown method {name!r}; valid: {', '.join(METHODS)}")
    accepted = spec.accepted()
    kwargs = dict(spec.fixed)
    for key, value in params.items():
        if key in spec.fixed:
            raise ValueError(f"method {name!r} fixes {key}={spec.fixed[key]!r}")
        target = spec.renames.get(key)
        if target is not None:
            if target not in params:
                kwargs[target] = value
        elif key in spec.ignores:
            continue
        elif key in accepted:
            kwargs[key] = value
        else:
            raise TypeError(
                f"method {name!r} takes no parameter {key!r}; it takes: {', '.join(accepted)}"
            )
    return spec.cls(**kwargs)


SYNC_METHODS = ("auto", "czo-iso", "czo", "zoomout")


def refine(
    method: str,
    shapes: Sequence[Shape],
    network: MapNetwork,
    schedule: tuple[int, int, int],
    *,
    executor: Executor | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> MapResult:
    """Refine ``network`` with one of :data:`SYNC_METHODS` on ``(k_init, k_final, step)``.

    ``"auto"`` records what it chose in the result's ``params["method_choice"]``
    (:class:`czo.sync.choice.MethodChoice`).

    ``progress`` wraps the iteration over dimensions (e.g. a tqdm bar) where the method has
    one.  Returns a :class:`~czo.sync.result.CZOResult` (CZO variants) or an
    :class:`~czo.maps.result.EdgeMapsResult` (ZoomOut).
    """
    if method not in SYNC_METHODS:
        raise ValueError(f"unknown method {method!r}; use one of {', '.join(SYNC_METHODS)}")
    k_init, k_final, step = schedule
    params = {"k_init": k_init, "k_final": k_final, "step": step, "executor": executor}
    if progress is not None and "progress" in METHODS[method].accepted():
        params["progress"] = progress
    return make_method(method, **params).fit(shapes, network)

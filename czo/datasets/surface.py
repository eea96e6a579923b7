"""The surface of the generated collection: a rest shape, its poses and its triangulations.

Every shape of :mod:`czo.datasets.synthetic` is ``scale_i * pose_i(rest_surface(u))`` for
parameter points ``u`` on the unit sphere ``S^2``.

* **Rest surface** (:func:`rest_surface`).  A tapered capsule along ``x`` (radius about 1,
  length about 7), written in conformal (Mercator) coordinates ``t = atanh(u_x)``,
  ``phi = atan2(u_z, u_y)``: the profile radius ``R(t)`` satisfies
  ``X'(t)^2 + R'(t)^2 = R(t)^2``, so the map from the sphere is conformal and small
  spherical triangles stay well shaped on the surface.  Six Gaussian bumps and one dent of
  different sizes, displaced along the normal at generic positions, the taper and slightly
  elliptic cross-sections that turn along the axis remove every symmetry of the capsule
  (mirrors, end-to-end flip, rotation about its axis) and keep the first 20 Laplacian
  eigenvalues well separated (relative gaps of about 3 % or more).
* **Poses** (:class:`Pose`).  The axis is swept along a smooth space curve (curvature of
  varying size and direction) with a uniform twist; cross-sections stay rigid.  The curvature
  is at most about ``0.16 * bend`` per unit radius, so fibres stretch by a few percent: the
  poses are near-isometric.
* **Triangulation** (:func:`relaxed_triangulation`).  Random parameter points with density
  proportional to the surface area element, relaxed by a few Lloyd-type steps weighted by
  surface area, triangulated by the convex hull of the sphere points (a spherical Delaunay
  triangulation), oriented outward.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation
from scipy.special import expit

from czo.geometry.mesh import face_areas

__all__ = ["Pose", "relaxed_triangulation", "rest_surface"]

# Rest-surface profile, in Mercator units t (radius 1): half-length of the cylindrical part,
# softness of the shoulders, and relative thickness difference between the two halves.
_HALF_T = 2.5
_SHOULDER = 0.5  # 0.5 keeps the caps smooth at the poles (corrections in powers of e^-2t)
_TAPER = 0.15
_T_GRID = np.linspace(-_HALF_T - 16.0, _HALF_T + 16.0, 8001)

# Bumps: (t, phi, height, width), no two of the same size, at generic positions; tuned so that
# the first 20 eigenvalues stay apart in every pose.
_BUMPS = np.array(
    [
        [2.05, 0.46, 0.70, 0.70],
        [-0.43, 3.62, 0.49, 0.47],
        [-0.33, 3.97, 0.42, 0.28],
        [-2.13, 4.02, 0.39, 0.52],
        [3.19, 3.51, 0.49, 0.39],
        [-2.62, 1.13, 0.27, 0.28],
        [2.57, 1.94, -0.30, 0.39],  # a dent
    ]
)

_ELLIPSE = 0.23  # cross-section semi-axes about 1 +- 0.23
_ELLIPSE_TURN = 0.3  # radians per unit length

_KAPPA_MAX = 0.1  # largest axis curvature at bend=1, per unit radius
_TWIST_MAX = 0.6  # largest end-to-end twist at bend=1, radians
_LLOYD_STEPS = 10


def _log_cosh(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(x, -x) - np.log(2.0)


def _log_radius(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``log R(t)`` and its derivative ``s(t) = R'/R`` (``|s| < 1``, so the profile exists)."""
    a, b = (t - _HALF_T) / _SHOULDER, (-t - _HALF_T) / _SHOULDER
    g = _SHOULDER * (np.logaddexp(0.0, a) + np.logaddexp(0.0, b))  # ~ max(|t| - HALF_T, 0)
    dg = expit(a) - expit(b)
    log_r = _TAPER * np.tanh(t) - _log_cosh(g)
    s = _TAPER / np.cosh(t) ** 2 - np.tanh(g) * dg
    return log_r, s


@cache
def _profile_table() -> tuple[np.ndarray, np.ndarray]:
    """``X(t)`` on ``_T_GRID`` (conformality fixes ``X' = sqrt(R^2 - R'^2)``) and the CDF of the
    area element ``R(t)^2 dt dphi``, used to sample points uniformly on the surface."""
    log_r, s = _log_radius(_T_GRID)
    r = np.exp(log_r)
    dx = r * np.sqrt(1.0 - s**2)
    dt = np.diff(_T_GRID)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]) * dt)])
    x -= np.interp(0.0, _T_GRID, x)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] ** 2 + r[:-1] ** 2) * dt)])
    return x, cdf / cdf[-1]


def _body(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bump-free capsule ``B(u)`` and its outward unit normal, both ``(n, 3)``."""
    x_table = _profile_table()[0]
    t = np.arctanh(np.clip(u[:, 0], -1.0 + 1e-15, 1.0 - 1e-15))
    log_r, s = _log_radius(t)
    # R(t) * (cos phi, sin phi) = lam * u_yz with the conformal factor lam = R cosh t.
    lam = np.exp(log_r + _log_cosh(t))
    yz = u[:, 1:]
    ring = yz / np.maximum(np.linalg.norm(yz, axis=1, keepdims=True), 1e-300)
    points = np.column_stack([np.interp(t, _T_GRID, x_table), lam[:, None] * yz])
    normals = np.column_stack([-s, np.sqrt(1.0 - s**2)[:, None] * ring])
    return points, normals


def _sphere_from_mercator(t: np.ndarray, phi: np.ndarray) -> np.ndarray:
    sech = 1.0 / np.cosh(t)
    return np.column_stack([np.tanh(t), sech * np.cos(phi), sech * np.sin(phi)])


@cache
def _bump_centres() -> np.ndarray:
    return _body(_sphere_from_mercator(_BUMPS[:, 0], _BUMPS[:, 1]))[0]


def rest_surface(u: np.ndarray) -> np.ndarray:
    """The rest shape at parameter points ``u``.

    Parameters
    ----------
    u : ndarray, shape (n, 3)
        Points on the unit sphere.

    Returns
    -------
    ndarray, shape (n, 3)
        Points on the rest surface (not area-normalised; radius about 1, long axis ``x``).
    """
    points, normals = _body(np.asarray(u, dtype=np.float64))
    # Bump sizes are measured in 3-D on the capsule, so they do not depend on the
    # (strongly non-uniform) scale of the parameterisation.
    d2 = ((points[:, None, :] - _bump_centres()[None]) ** 2).sum(axis=2)
    height = (_BUMPS[:, 2] * np.exp(-0.5 * d2 / _BUMPS[:, 3] ** 2)).sum(axis=1)
    # Elliptic cross-sections whose orientation turns along the axis split the eigenvalue
    # pairs of the round capsule; R^2 cos(2 phi) = y^2 - z^2 is smooth at the poles.
    turn = _ELLIPSE_TURN * points[:, 0]
    c, s = np.cos(turn), np.sin(turn)
    y, z = points[:, 1], points[:, 2]
    height += _ELLIPSE * ((c * y + s * z) ** 2 - (c * z - s * y) ** 2)
    return points + height[:, None] * normals


def _sample_surface_uniform(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 3)`` sphere points whose rest-surface images are uniform in area (bumps aside)."""
    cdf = _profile_table()[1]
    t = np.interp(rng.random(n), cdf, _T_GRID)
    return _sphere_from_mercator(t, rng.uniform(0.0, 2.0 * np.pi, n))


def _sphere_delaunay(u: np.ndarray) -> np.ndarray:
    """Faces ``(m, 3)`` of the convex hull of unit vectors ``u``, oriented outward."""
    faces = ConvexHull(u).simplices.astype(np.int64)
    if np.unique(faces).size != u.shape[0]:
        raise RuntimeError("spherical triangulation dropped vertices (coincident points)")
    normal = np.cross(u[faces[:, 1]] - u[faces[:, 0]], u[faces[:, 2]] - u[faces[:, 0]])
    flip = np.einsum("ij,ij->i", normal, u[faces[:, 0]]) < 0
    faces[flip] = faces[flip][:, ::-1]
    return faces


def relaxed_triangulation(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Blue-noise parameter points ``(n, 3)`` and their outward faces ``(m, 3)``.

    Each step moves a vertex to the centroid of its incident parameter triangles weighted by
    their *surface* area (a discrete Lloyd step for the surface area density), which spaces
    the vertices evenly on the rest surface.
    """
    u = _sample_surface_uniform(rng, n)
    for _ in range(_LLOYD_STEPS):
        faces = _sphere_delaunay(u)
        area = face_areas(rest_surface(u), faces)
        weighted = area[:, None] * u[faces].sum(axis=1)
        idx = faces.ravel()
        u = np.column_stack(
            [np.bincount(idx, np.repeat(weighted[:, c], 3), minlength=n) for c in range(3)]
        )
        u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, _sphere_delaunay(u)


@dataclass(frozen=True)
class Pose:
    """A near-isometric deformation of the rest surface: the long axis is swept along a curve.

    The axis point at arclength ``s`` (rest coordinate ``x = s``) moves to ``gamma(s)`` and the
    cross-section plane is carried rigidly by the curve's frame, which turns with curvature
    ``kappa * (1 + kappa_slope * s / 3.5)`` in the direction
    ``direction + direction_drift * s / 3.5`` and twists uniformly by ``twist`` radians over
    the length.  Fibres at distance ``d`` from the axis stretch by ``1 - kappa * d``.

    Attributes
    ----------
    kappa, kappa_slope, direction, direction_drift, twist : float
    """

    kappa: float = 0.0
    kappa_slope: float = 0.0
    direction: float = 0.0
    direction_drift: float = 0.0
    twist: float = 0.0

    _HALF_LENGTH = 3.5  # rest half-length along x, sets the scale of the curvature profile
    _REACH = 5.0  # the frame is integrated over |s| <= _REACH; rest points have |x| < 4.5
    _STEP = 0.02

    @classmethod
    def random(cls, rng: np.random.Generator, bend: float = 1.0) -> Pose:
        """A random pose; ``bend`` scales curvature and twist (0 gives the rest shape)."""
        return cls(
            kappa=bend * _KAPPA_MAX * rng.uniform(0.4, 1.0),
            kappa_slope=rng.uniform(-0.5, 0.5),
            direction=rng.uniform(0.0, 2.0 * np.pi),
            direction_drift=rng.uniform(-0.8, 0.8),
            twist=bend * _TWIST_MAX * rng.uniform(-1.0, 1.0),
        )

    def _frame_spline(self) -> CubicSpline:
        """Spline of ``[gamma (3), frame (9)]`` over arclength, integrated from ``s = 0``."""
        m = int(np.ceil(self._REACH / self._STEP))
        s = self._STEP * np.arange(-m, m + 1)
        mid = 0.5 * (s[1:] + s[:-1]) / self._HALF_LENGTH
        kappa = self.kappa * (1.0 + self.kappa_slope * mid)
        psi = self.direction + self.direction_drift * mid
        tau = self.twist / (2.0 * self._HALF_LENGTH)
        # The frame Q = [T N1 N2] obeys Q' = Q [w]_x with w = (tau, -k2, k1) in frame axes.
        w = np.column_stack([np.full(mid.size, tau), -kappa * np.sin(psi), kappa * np.cos(psi)])
        steps = Rotation.from_rotvec(self._STEP * w).as_matrix()
        frames = np.empty((s.size, 3, 3))
        frames[m] = np.eye(3)
        for k in range(m, 2 * m):
            frames[k + 1] = frames[k] @ steps[k]
        for k in range(m - 1, -1, -1):
            frames[k] = frames[k + 1] @ steps[k].T
        tangent = frames[:, :, 0]
        incr = 0.5 * self._STEP * (tangent[1:] + tangent[:-1])
        gamma = np.zeros((s.size, 3))
        gamma[m + 1 :] = np.cumsum(incr[m:], axis=0)
        gamma[:m] = -np.cumsum(incr[:m][::-1], axis=0)[::-1]
        return CubicSpline(s, np.column_stack([gamma, frames.reshape(-1, 9)]))

    def deform(self, x: np.ndarray) -> np.ndarray:
        """Posed positions ``(n, 3)`` of rest-surface points ``x`` ``(n, 3)``."""
        x = np.asarray(x, dtype=np.float64)
        values = self._frame_spline()(x[:, 0])
        frames = values[:, 3:].reshape(-1, 3, 3)
        return values[:, :3] + frames[:, :, 1] * x[:, 1:2] + frames[:, :, 2] * x[:, 2:3]

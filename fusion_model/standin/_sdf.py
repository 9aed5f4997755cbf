"""The stand-in's body as a signed distance field: a smooth union of anthropometric parts.

Parts are ellipsoids and tapered capsules ("round cones") placed along the rest skeleton of
:mod:`._anatomy`, metres, SMPL canonical frame (y up, facing +z, left along +x). The field is
negative inside. Parts are listed for the left side and the midline and mirrored (x -> -x),
and :func:`body_sdf` evaluates at ``|x|`` so the field is exactly mirror symmetric.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator

# Ellipsoids: centre (x, y, z), radii (rx, ry, rz), metres. x > 0 ones are mirrored.
_ELLIPSOIDS: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    # torso details on top of the swept trunk
    ((0.062, -0.320, -0.040), (0.082, 0.090, 0.070)),  # buttock
    ((0.060, 0.125, 0.055), (0.068, 0.055, 0.062)),  # pectoral
    ((0.168, 0.232, -0.020), (0.058, 0.056, 0.056)),  # deltoid
    # head
    ((0.0, 0.412, 0.035), (0.078, 0.105, 0.098)),  # cranium
    ((0.0, 0.355, 0.070), (0.056, 0.045, 0.062)),  # jaw and chin
    ((0.0, 0.405, 0.132), (0.014, 0.024, 0.020)),  # nose
    ((0.074, 0.410, 0.030), (0.012, 0.028, 0.018)),  # ear
    # arm and hand
    ((0.300, 0.222, -0.028), (0.100, 0.044, 0.046)),  # biceps and triceps
    ((0.525, 0.216, -0.042), (0.105, 0.035, 0.040)),  # forearm muscles
    ((0.752, 0.212, -0.052), (0.058, 0.019, 0.044)),  # palm
    ((0.822, 0.208, -0.058), (0.046, 0.013, 0.040)),  # fingers (a mitten)
    # leg and foot
    ((0.090, -0.470, 0.012), (0.068, 0.150, 0.080)),  # thigh muscles, deeper than wide
    ((0.105, -0.680, 0.036), (0.050, 0.060, 0.052)),  # knee
    ((0.100, -0.800, -0.012), (0.051, 0.120, 0.054)),  # calf
    ((0.105, -1.122, 0.050), (0.044, 0.040, 0.118)),  # foot
    ((0.088, -1.118, -0.040), (0.035, 0.040, 0.040)),  # heel
)

# Round cones: end a, end b, radius at a, radius at b, metres. x > 0 ones are mirrored.
_CONES: tuple[tuple[tuple[float, float, float], tuple[float, float, float], float, float], ...] = (
    ((0.0, 0.250, -0.012), (0.0, 0.372, 0.018), 0.058, 0.052),  # neck
    ((0.0, 0.268, -0.025), (0.150, 0.245, -0.022), 0.060, 0.045),  # trapezius
    ((0.173, 0.228, -0.017), (0.430, 0.215, -0.040), 0.050, 0.038),  # upper arm
    ((0.430, 0.215, -0.040), (0.690, 0.218, -0.046), 0.036, 0.025),  # forearm
    ((0.712, 0.210, -0.020), (0.768, 0.204, 0.018), 0.014, 0.011),  # thumb
    ((0.078, -0.330, 0.012), (0.105, -0.680, 0.030), 0.079, 0.054),  # thigh
    ((0.105, -0.690, 0.025), (0.088, -1.090, -0.013), 0.049, 0.032),  # shin
)

# The trunk: an ellipse swept along y. Rows: height y, half-width (x), half-depth (z), centre z.
_TRUNK_PROFILE = np.array([
    (-0.420, 0.120, 0.080, -0.005),  # crotch
    (-0.330, 0.163, 0.102, -0.008),  # hips, widest
    (-0.220, 0.158, 0.104, 0.008),
    (-0.100, 0.140, 0.100, 0.025),  # waist
    (0.000, 0.142, 0.100, 0.024),
    (0.100, 0.155, 0.108, 0.014),  # chest
    (0.180, 0.158, 0.100, 0.000),
    (0.250, 0.135, 0.078, -0.015),  # shoulder line
    (0.285, 0.090, 0.060, -0.020),
])

SMOOTHNESS = 0.010
"""Smooth-union width (metres): how far neighbouring parts fill in the creases between them."""


def _flip(q: tuple[float, float, float]) -> np.ndarray:
    return np.array((-q[0], q[1], q[2]))


def _all_parts() -> tuple[list[tuple[np.ndarray, np.ndarray]], list[tuple[np.ndarray, np.ndarray, float, float]]]:
    """Every ellipsoid and cone, left-side ones followed by their mirror images."""
    ellipsoids = [(np.array(c), np.array(r)) for c, r in _ELLIPSOIDS]
    ellipsoids += [(_flip(c), np.array(r)) for c, r in _ELLIPSOIDS if c[0] > 0.0]
    cones = [(np.array(a), np.array(b), ra, rb) for a, b, ra, rb in _CONES]
    cones += [(_flip(a), _flip(b), ra, rb) for a, b, ra, rb in _CONES if a[0] > 0.0 or b[0] > 0.0]
    return ellipsoids, cones


def _ellipsoid_sdf(p: np.ndarray, centre: np.ndarray, radii: np.ndarray) -> np.ndarray:
    # Quilez's first-order ellipsoid distance: exact on the surface, a bound near it.
    q = (p - centre) / radii
    k0 = np.linalg.norm(q, axis=-1)
    k1 = np.linalg.norm(q / radii, axis=-1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def _cone_sdf(p: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(p - closest, axis=-1) - (ra + t * (rb - ra))


def _trunk_sdf(p: np.ndarray) -> np.ndarray:
    # Profile values interpolated in height; an ellipse distance in x-z, capped at both ends.
    prof = _TRUNK_PROFILE
    y = np.clip(p[:, 1], prof[0, 0], prof[-1, 0])
    a, b, c = (PchipInterpolator(prof[:, 0], prof[:, i])(y) for i in (1, 2, 3))
    q = np.stack([p[:, 0] / a, (p[:, 2] - c) / b], axis=-1)
    k0 = np.linalg.norm(q, axis=-1)
    k1 = np.linalg.norm(q / np.stack([a, b], axis=-1), axis=-1)
    d = k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)
    return np.maximum(d, np.maximum(prof[0, 0] - p[:, 1], p[:, 1] - prof[-1, 0]))


def _part_distances(p: np.ndarray) -> np.ndarray:
    """``(K, N)`` signed distance of each point ``p (N, 3)`` to each part."""
    ellipsoids, cones = _all_parts()
    out = [_ellipsoid_sdf(p, c, r) for c, r in ellipsoids]
    out += [_cone_sdf(p, a, b, ra, rb) for a, b, ra, rb in cones]
    out.append(_trunk_sdf(p))
    return np.stack(out)


def body_sdf(points: np.ndarray, chunk: int = 200_000) -> np.ndarray:
    """Signed distance (metres, negative inside) of ``points (N, 3)`` to the stand-in's rest surface.

    Evaluated at ``(|x|, y, z)`` so that the field is bit-for-bit mirror symmetric.
    """
    pts = np.abs(points) * np.array([1.0, 0.0, 0.0]) + points * np.array([0.0, 1.0, 1.0])
    out = np.empty(len(pts))
    for s in range(0, len(pts), chunk):
        d = _part_distances(pts[s:s + chunk])
        m = d.min(axis=0)
        # Exponential smooth minimum, shifted by the plain minimum for stability.
        out[s:s + chunk] = m - SMOOTHNESS * np.log(np.exp(-(d - m) / SMOOTHNESS).sum(axis=0))
    return out


def body_sdf_gradient(points: np.ndarray, step: float = 1e-4) -> np.ndarray:
    """``(N, 3)`` central-difference gradient of :func:`body_sdf` (unit length near the surface)."""
    grads = []
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = step
        grads.append((body_sdf(points + e) - body_sdf(points - e)) / (2 * step))
    return np.stack(grads, axis=-1)

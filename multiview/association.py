"""Several people per view: which detections in different cameras are the same person.

Across views (one frame), detections are matched with the calibrated geometry: every
detection carries a few *anchor* points of its monocular body in its camera frame
(metres, OpenCV axes). Their viewing rays do not depend on the monocular depth, which
is the least reliable part of a SAM 3D Body prediction, so two detections of one person
in two cameras have anchor rays that (nearly) intersect. The cost of a pair is

    cost = mean_k dist(ray_a,k, ray_b,k) + mono_weight * |centroid_a - centroid_b|

(metres: the mean closest-approach distance of corresponding anchor rays, plus a small
term on the monocular 3D centroids in the world, which separates two people standing on
one epipolar line). Cameras are added one at a time; each step is an assignment
(:func:`scipy.optimize.linear_sum_assignment`) between the people found so far and the
new camera's detections; pairs above ``max_cost`` are not matched. A person seen by one
camera only is still a person (flagged single-view by the pipeline).

Over time, :class:`Tracker` keeps identities by 3D proximity of the fused root joint,
with a constant-velocity prediction so that two people crossing keep their ids; the root of a
person seen by one camera is compared mostly across that camera's ray (its depth is monocular).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from calib.rig import Rig

DEFAULT_MAX_COST = 0.30
"""Metres; a mean anchor-ray distance above this is not the same person."""

DEFAULT_MONO_WEIGHT = 0.2
"""Weight of the monocular centroid distance in the pair cost (depth errors are large)."""

ALONG_RAY_WEIGHT = 0.25
"""Weight of the along-ray part of a single-view root's distance to a track: a monocular depth
is uncertain by about 6 % (25 cm at 4 m), its direction by about 1.5 cm."""


@dataclass(frozen=True)
class Rays:
    """Anchor rays of D detections of one camera, world frame.

    Attributes:
        origin: ``[3]`` camera centre, metres, world frame.
        directions: ``[D, K, 3]`` unit ray directions of the K anchors, world frame.
        centroids: ``[D, 3]`` monocular centroid of the anchors, metres, world frame.
    """

    origin: np.ndarray
    directions: np.ndarray
    centroids: np.ndarray

    @property
    def count(self) -> int:
        return int(self.directions.shape[0])

    def select(self, index: int) -> "Rays":
        """The rays of detection ``index`` alone (``count == 1``)."""
        return Rays(self.origin, self.directions[index:index + 1], self.centroids[index:index + 1])


def rays_from_anchors(rig: Rig, camera: int, anchors_cam: np.ndarray) -> Rays:
    """Anchor points ``[D, K, 3]`` (camera frame, metres) of camera ``camera`` -> world :class:`Rays`."""
    cam = rig[camera]
    a = np.asarray(anchors_cam, dtype=np.float64)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"anchors of camera '{cam.name}': expected shape [D, K, 3], got {list(a.shape)}")
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    d = (a / np.maximum(n, 1e-9)) @ cam.R  # R^T d, row vectors
    centroids = cam.to_world(a.mean(axis=1))
    return Rays(cam.center, d, centroids)


def ray_distance(o1: np.ndarray, d1: np.ndarray, o2: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Closest-approach distance of rays ``o + s d`` (``s >= 0``), broadcast over leading dims.

    ``o1, o2``: ``[..., 3]`` origins; ``d1, d2``: ``[..., 3]`` unit directions; metres.
    Restricting to ``s >= 0`` (in front of the cameras) keeps rays pointing away from each
    other from looking consistent.
    """
    w0 = o1 - o2
    b = np.sum(d1 * d2, axis=-1)
    d = np.sum(d1 * w0, axis=-1)
    e = np.sum(d2 * w0, axis=-1)
    denom = 1.0 - b * b
    parallel = denom < 1e-9
    safe = np.where(parallel, 1.0, denom)
    s = np.where(parallel, 0.0, (b * e - d) / safe)
    t = np.where(parallel, e, (e - b * d) / safe)
    s = np.maximum(s, 0.0)
    # With s clamped, the best t for that s; then re-clamp t and refit s.
    t = np.maximum(b * s + e, 0.0)
    s = np.maximum(b * t - d, 0.0)
    diff = w0 + s[..., None] * d1 - t[..., None] * d2
    return np.linalg.norm(diff, axis=-1)


def pair_costs(a: Rays, b: Rays, mono_weight: float = DEFAULT_MONO_WEIGHT) -> np.ndarray:
    """``[Da, Db]`` costs (metres) between the detections of two cameras (see module doc)."""
    if a.count == 0 or b.count == 0:
        return np.zeros((a.count, b.count))
    da = a.directions[:, None]  # [Da, 1, K, 3]
    db = b.directions[None, :]  # [1, Db, K, 3]
    ray = ray_distance(a.origin, da, b.origin, db).mean(axis=-1)
    mono = np.linalg.norm(a.centroids[:, None] - b.centroids[None, :], axis=-1)
    return ray + mono_weight * mono


def associate(
    rays: Sequence[Rays], max_cost: float = DEFAULT_MAX_COST, mono_weight: float = DEFAULT_MONO_WEIGHT
) -> list[list[tuple[int, int]]]:
    """Group the detections of one frame into people.

    Args:
        rays: per camera (rig order), the :class:`Rays` of its detections (``count`` may be 0).
        max_cost: metres; pairs costing more are different people.
        mono_weight: weight of the monocular centroid term.

    Returns:
        one list per person of ``(camera_index, detection_index)``, at most one per camera,
        ordered by camera. People are ordered by their first camera, then detection index.
    """
    people: list[list[tuple[int, int]]] = []
    for c, r in enumerate(rays):
        if r.count == 0:
            continue
        unmatched = set(range(r.count))
        if people:
            cost = np.stack([
                np.mean([pair_costs(rays[mc].select(md), r, mono_weight)[0] for mc, md in members], axis=0)
                for members in people
            ])
            rows, cols = linear_sum_assignment(cost)
            for p, d in zip(rows, cols):
                if cost[p, d] <= max_cost:
                    people[p].append((c, int(d)))
                    unmatched.discard(int(d))
        people.extend([[(c, d)] for d in sorted(unmatched)])
    return people


@dataclass
class _Track:
    id: int
    position: np.ndarray  # [3] m, world
    velocity: np.ndarray  # [3] m/s
    time: float
    hits: int = 1


@dataclass
class Tracker:
    """Stable identities over time by 3D proximity of each person's root (world, metres).

    Attributes:
        max_distance: metres; a person further than this from every predicted track
            position starts a new track.
        max_missing_s: seconds a track survives without being seen.
        max_speed: m/s; faster apparent root motion (noise) is clipped in the velocity.
    """

    max_distance: float = 0.6
    max_missing_s: float = 1.0
    max_speed: float = 3.0
    _tracks: list[_Track] = field(default_factory=list, repr=False)
    _next_id: int = field(default=0, repr=False)

    def update(self, positions: np.ndarray, timestamp: float, ray_origins: np.ndarray | None = None) -> np.ndarray:
        """Assign ids to the people of one frame.

        Args:
            positions: ``[K, 3]`` root positions, world frame, metres.
            timestamp: seconds; frames must come in increasing time.
            ray_origins: ``[K, 3]`` for people seen by one camera, that camera's centre (their
                root lies on its ray at a monocular depth, uncertain by decimetres); NaN rows
                (or ``None``) for people triangulated from several views. A single-view root's
                distance to a track counts its along-ray part at :data:`ALONG_RAY_WEIGHT`.
        """
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        t = float(timestamp)
        self._tracks = [tr for tr in self._tracks if t - tr.time <= self.max_missing_s]
        ids = np.full(len(pos), -1, dtype=np.int64)
        origins = None if ray_origins is None else np.asarray(ray_origins, dtype=np.float64).reshape(-1, 3)
        if self._tracks and len(pos):
            pred = np.stack([tr.position + tr.velocity * (t - tr.time) for tr in self._tracks])
            last = np.stack([tr.position for tr in self._tracks])
            # The nearer of the predicted and the last position: a velocity thrown off by one
            # noisy root must not lose a person standing still.
            cost = np.minimum(self._distance(pred, pos, origins), self._distance(last, pos, origins))
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols):
                if cost[r, c] <= self.max_distance:
                    tr = self._tracks[r]
                    dt = t - tr.time
                    if origins is not None and np.isfinite(origins[c]).all():
                        # One view: trust its ray, not its depth. The track moves to the point of
                        # the ray nearest to where it was predicted; its velocity stays.
                        d = pos[c] - origins[c]
                        d /= max(np.linalg.norm(d), 1e-9)
                        new = origins[c] + d * float((pred[r] - origins[c]) @ d)
                    else:
                        new = pos[c].copy()
                        if dt > 0:
                            v = (new - tr.position) / dt
                            speed = np.linalg.norm(v)
                            if speed > self.max_speed:
                                v *= self.max_speed / speed
                            # Smooth the velocity: one noisy root should not throw the prediction.
                            tr.velocity = v if tr.hits == 1 else 0.7 * tr.velocity + 0.3 * v
                    tr.position, tr.time, tr.hits = new, t, tr.hits + 1
                    ids[c] = tr.id
        for c in np.flatnonzero(ids < 0):
            self._tracks.append(_Track(self._next_id, pos[c].copy(), np.zeros(3), t))
            ids[c] = self._next_id
            self._next_id += 1
        return ids

    @staticmethod
    def _distance(tracks: np.ndarray, pos: np.ndarray, ray_origins: np.ndarray | None) -> np.ndarray:
        """``[N, K]`` distances of track positions to roots, single-view roots measured along/across their ray."""
        diff = tracks[:, None] - pos[None]  # [N, K, 3]
        dist = np.linalg.norm(diff, axis=-1)
        if ray_origins is None:
            return dist
        o = np.asarray(ray_origins, dtype=np.float64).reshape(-1, 3)
        single = np.isfinite(o).all(axis=1)
        if single.any():
            d = pos[single] - o[single]
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
            along = np.sum(diff[:, single] * d[None], axis=-1)
            across = np.linalg.norm(diff[:, single] - along[..., None] * d[None], axis=-1)
            dist[:, single] = np.hypot(across, ALONG_RAY_WEIGHT * along)
        return dist


@dataclass(frozen=True)
class Fragments:
    """What :func:`resolve_fragments` did with the tracks shorter than the minimum.

    Attributes:
        merged: fragment id -> id of the longer track it continues.
        dropped: fragment ids dropped as spurious (each overlaps, in time, every track near it).
    """

    merged: dict[int, int]
    dropped: tuple[int, ...]


def resolve_fragments(ids: np.ndarray, frames: np.ndarray, roots: np.ndarray, ray_origins: np.ndarray, *,
                      min_frames: int, max_distance: float, max_gap_frames: int) -> tuple[np.ndarray, Fragments]:
    """Merge each track shorter than ``min_frames`` into the longer track it continues, or drop it.

    A fragment continues a longer track when they share no frame, the fragment lies within
    ``max_gap_frames`` of that track's frames, and in each of its frames its root is within
    ``max_distance`` of the track's root interpolated (held at the ends) to that frame, measured as
    :class:`Tracker` does (a single-view root mostly across its ray). The nearest such track wins.
    Fragments that continue no track are spurious: a duplicate of a person (a detection that
    association failed to link across views) or a ghost; their rows are marked ``-1``.

    Args:
        ids: ``[N]`` track id per row. frames: ``[N]`` timeline frame per row.
        roots: ``[N, 3]`` root positions, world frame, metres.
        ray_origins: ``[N, 3]`` camera centre for single-view rows, NaN for multi-view ones.
        min_frames: tracks with fewer rows are fragments.
        max_distance: metres.
        max_gap_frames: frames a fragment may lie beyond the track's first or last frame.

    Returns:
        the new ids (``-1``: dropped) and what was done, as :class:`Fragments`.
    """
    ids = np.asarray(ids, dtype=np.int64)
    frames = np.asarray(frames, dtype=np.int64)
    roots = np.asarray(roots, np.float64)
    ray_origins = np.asarray(ray_origins, np.float64)
    uniq, counts = np.unique(ids, return_counts=True)
    long_tracks = {}
    for t in uniq[counts >= min_frames]:
        sel = ids == t
        order = np.argsort(frames[sel], kind="stable")
        long_tracks[int(t)] = (frames[sel][order], roots[sel][order])
    out = ids.copy()
    merged: dict[int, int] = {}
    dropped: list[int] = []
    for f in uniq[counts < min_frames]:
        sel = ids == f
        ff, pos, org = frames[sel], roots[sel], ray_origins[sel]
        best: tuple[float, int] | None = None
        for t, (tf, tp) in long_tracks.items():
            if np.isin(ff, tf).any():
                continue
            gap = np.maximum(tf[0] - ff, ff - tf[-1])
            if gap.max() > max_gap_frames:
                continue
            pred = np.stack([np.interp(ff, tf, tp[:, k]) for k in range(3)], axis=1)
            cost = float(np.diagonal(Tracker._distance(pred, pos, org)).max())
            if cost <= max_distance and (best is None or cost < best[0]):
                best = (cost, t)
        if best is None:
            out[sel] = -1
            dropped.append(int(f))
        else:
            out[sel] = best[1]
            merged[int(f)] = best[1]
    return out, Fragments(merged, tuple(dropped))

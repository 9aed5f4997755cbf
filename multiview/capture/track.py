"""One camera's predictions over a whole recording, as dense ``[T, P, ...]`` arrays."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from fusion_model._checks import check_shape
from multiview.predictions import View


@dataclass(frozen=True)
class BadEntry:
    """A frame (or one person of it) that could not be used, and why.

    Attributes:
        camera: the camera's name.
        frame: the frame number, or ``None`` for a file that names no frame.
        person: the person index, or ``None`` when the whole frame is lost.
        file: the file at fault.
        key: the key at fault ('' when the file as a whole is unreadable).
        reason: what was expected and what was found.
    """

    camera: str
    frame: int | None
    person: int | None
    file: str
    key: str
    reason: str

    def __str__(self) -> str:
        where = f"{self.camera} frame {self.frame}" + (f" person {self.person}" if self.person is not None else "")
        return f"{where}: {self.file}" + (f": key '{self.key}'" if self.key else "") + f": {self.reason}"


@dataclass(frozen=True, eq=False)
class CameraTrack:
    """Every prediction of one camera: T frames, up to P persons per frame.

    Person slots are the estimator's list order within each frame (not identities:
    association over time and views is :mod:`multiview.association`'s job). Slots
    where ``valid`` is False hold zeros.

    Attributes:
        name: the camera's name.
        frame_ids: ``[T]`` int64 frame numbers, increasing.
        timestamps: ``[T]`` float64 seconds, the camera's clock.
        vertices: ``[T, P, N, 3]`` float32 (or float16 when packed so) metres, OpenCV camera
            axes, relative to ``cam_t`` (``pred_vertices``; N = 18439 for MHR).
        cam_t: ``[T, P, 3]`` float32 metres, camera frame (``pred_cam_t``).
        keypoints_3d: ``[T, P, K, 3]`` float32 metres, relative to ``cam_t``.
        keypoints_2d: ``[T, P, K, 2]`` float32 pixels.
        bbox: ``[T, P, 4]`` float32 pixels, xyxy.
        focal_length: ``[T, P]`` float64 pixels, NaN where the prediction had none.
        score: ``[T, P]`` float64 detection score, NaN where the prediction had none.
        valid: ``[T, P]`` bool, a person is present in that slot.
        extra: other per-person keys, ``[T, P, ...]`` each (zeros where absent).
        extra_valid: ``[T, P]`` bool per extra key, the key was present.
    """

    name: str
    frame_ids: np.ndarray
    timestamps: np.ndarray
    vertices: np.ndarray
    cam_t: np.ndarray
    keypoints_3d: np.ndarray
    keypoints_2d: np.ndarray
    bbox: np.ndarray
    focal_length: np.ndarray
    score: np.ndarray
    valid: np.ndarray
    extra: Mapping[str, np.ndarray] = field(default_factory=dict)
    extra_valid: Mapping[str, np.ndarray] = field(default_factory=dict)

    ARRAYS: ClassVar[tuple[str, ...]] = (
        "vertices", "cam_t", "keypoints_3d", "keypoints_2d", "bbox", "focal_length", "score", "valid")

    SHAPES: ClassVar[dict[str, list[int | str]]] = {
        "vertices": ["T", "P", "N", 3], "cam_t": ["T", "P", 3], "keypoints_3d": ["T", "P", "K", 3],
        "keypoints_2d": ["T", "P", "K", 2], "bbox": ["T", "P", 4], "focal_length": ["T", "P"],
        "score": ["T", "P"], "valid": ["T", "P"],
    }

    def __post_init__(self) -> None:
        T, P = self.valid.shape if self.valid.ndim == 2 else (-1, -1)
        shapes = {"frame_ids": (self.frame_ids, ["T"]), "timestamps": (self.timestamps, ["T"]),
                  **{k: (getattr(self, k), spec) for k, spec in self.SHAPES.items()}}
        sizes = {"T": T, "P": P}
        for key, (arr, spec) in shapes.items():
            check_shape(arr, spec, f"camera '{self.name}': {key}")
            for s, n in zip(spec, arr.shape):
                if isinstance(s, str) and sizes.setdefault(s, n) != n:
                    raise ValueError(f"camera '{self.name}': {key}: {s} = {n}, other arrays have {sizes[s]}")
        for k, arr in (*self.extra.items(), *self.extra_valid.items()):
            if arr.shape[:2] != (T, P):
                raise ValueError(f"camera '{self.name}': extra '{k}' must start with [T={T}, P={P}], got {list(arr.shape)}")

    @property
    def num_frames(self) -> int:
        return int(self.valid.shape[0])

    @property
    def num_persons(self) -> int:
        """P, the most persons any frame holds."""
        return int(self.valid.shape[1])

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[2])

    def pred_vertices(self, t: int | slice = slice(None), p: int | slice = slice(None)) -> np.ndarray:
        """float32 metres relative to ``cam_t`` (the estimator's ``pred_vertices``) of frames ``t``, slots ``p``."""
        return np.asarray(self.vertices[t, p], dtype=np.float32)

    def vertices_cam(self, t: int | slice = slice(None), p: int | slice = slice(None)) -> np.ndarray:
        """float32 metres, camera frame (OpenCV axes): ``pred_vertices + cam_t`` of frames ``t``, slots ``p``."""
        return self.pred_vertices(t, p) + np.asarray(self.cam_t[t, p])[..., None, :]

    def views(self, t: int) -> list[View]:
        """The persons of frame index ``t`` (not frame number) as :class:`View` objects."""
        out = []
        for p in np.flatnonzero(self.valid[t]):
            focal, score = float(self.focal_length[t, p]), float(self.score[t, p])
            out.append(View(
                vertices=self.pred_vertices(t, p),
                cam_t=np.asarray(self.cam_t[t, p]),
                keypoints_3d=np.asarray(self.keypoints_3d[t, p]),
                keypoints_2d=np.asarray(self.keypoints_2d[t, p]),
                bbox=np.asarray(self.bbox[t, p]),
                focal_length=None if np.isnan(focal) else focal,
                score=None if np.isnan(score) else score,
                person=int(p),
                source=f"{self.name}/frame {int(self.frame_ids[t])}[{int(p)}]",
                extra={k: np.asarray(v[t, p]) for k, v in self.extra.items() if self.extra_valid[k][t, p]},
            ))
        return out

    @classmethod
    def from_views(
        cls,
        name: str,
        frame_ids: Sequence[int] | np.ndarray,
        timestamps: Sequence[float] | np.ndarray,
        frames: Sequence[Sequence[View | None]],
        *,
        num_vertices: int | None = None,
        num_keypoints: int | None = None,
        vertex_dtype: type = np.float32,
    ) -> tuple[CameraTrack, list[BadEntry]]:
        """Stack per-frame lists of views (index = person slot; ``None`` = empty slot).

        Views whose vertex or keypoint count, or whose extra key shapes, differ from the
        first view's (or from ``num_vertices`` / ``num_keypoints``) are left out and
        returned as :class:`BadEntry` items, never dropped silently.
        """
        frame_ids = np.asarray(frame_ids, dtype=np.int64)
        timestamps = np.asarray(timestamps, dtype=np.float64)
        if len(frames) != len(frame_ids):
            raise ValueError(f"camera '{name}': {len(frames)} frames but {len(frame_ids)} frame ids")
        first = next((v for f in frames for v in f if v is not None), None)
        N = num_vertices if num_vertices is not None else (first.num_vertices if first else 0)
        K = num_keypoints if num_keypoints is not None else (first.num_keypoints if first else 0)
        extra_spec: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
        bad: list[BadEntry] = []
        kept: list[list[View | None]] = []
        for t, persons in enumerate(frames):
            row: list[View | None] = []
            for v in persons:
                reason = key = ""
                if v is not None:
                    if v.num_vertices != N:
                        key, reason = "pred_vertices", f"has {v.num_vertices} vertices, the capture's others have {N}"
                    elif v.num_keypoints != K:
                        key, reason = "pred_keypoints_3d", f"has {v.num_keypoints} keypoints, the capture's others have {K}"
                    else:
                        for k, a in v.extra.items():
                            spec = extra_spec.setdefault(k, (a.shape, a.dtype))
                            if spec != (a.shape, a.dtype):
                                key, reason = k, f"shape {list(a.shape)} {a.dtype}, the capture's others have {list(spec[0])} {spec[1]}"
                                break
                if reason:
                    bad.append(BadEntry(name, int(frame_ids[t]), v.person, v.source, key, reason))
                    v = None
                row.append(v)
            kept.append(row)
        T, P = len(kept), max((len(r) for r in kept), default=0)
        arrays = {
            "vertices": np.zeros((T, P, N, 3), vertex_dtype),
            "cam_t": np.zeros((T, P, 3), np.float32),
            "keypoints_3d": np.zeros((T, P, K, 3), np.float32),
            "keypoints_2d": np.zeros((T, P, K, 2), np.float32),
            "bbox": np.zeros((T, P, 4), np.float32),
            "focal_length": np.full((T, P), np.nan),
            "score": np.full((T, P), np.nan),
            "valid": np.zeros((T, P), bool),
        }
        extra = {k: np.zeros((T, P, *shape), dtype) for k, (shape, dtype) in extra_spec.items()}
        extra_valid = {k: np.zeros((T, P), bool) for k in extra_spec}
        for t, row in enumerate(kept):
            for p, v in enumerate(row):
                if v is None:
                    continue
                arrays["vertices"][t, p] = v.vertices
                arrays["cam_t"][t, p] = v.cam_t
                arrays["keypoints_3d"][t, p] = v.keypoints_3d
                arrays["keypoints_2d"][t, p] = v.keypoints_2d
                arrays["bbox"][t, p] = v.bbox
                arrays["focal_length"][t, p] = np.nan if v.focal_length is None else v.focal_length
                arrays["score"][t, p] = np.nan if v.score is None else v.score
                arrays["valid"][t, p] = True
                for k, a in v.extra.items():
                    extra[k][t, p] = a
                    extra_valid[k][t, p] = True
        return cls(name, frame_ids, timestamps, extra=extra, extra_valid=extra_valid, **arrays), bad

    def without_extra(self, keys: Sequence[str]) -> CameraTrack:
        """The same track without the extra keys ``keys`` (e.g. ``mask``, an image-sized array per person)."""
        unknown = sorted(set(keys) - set(self.extra))
        if unknown:
            raise KeyError(f"camera '{self.name}': no extra keys {unknown}; it has {sorted(self.extra)}")
        return replace(self, extra={k: v for k, v in self.extra.items() if k not in keys},
                       extra_valid={k: v for k, v in self.extra_valid.items() if k not in keys})

    def equals(self, other: CameraTrack) -> bool:
        """Bit-identical arrays (NaN equal to NaN) and the same name."""
        def same(a: np.ndarray, b: np.ndarray) -> bool:
            return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        return (self.name == other.name and same(self.frame_ids, other.frame_ids)
                and same(self.timestamps, other.timestamps)
                and all(same(getattr(self, k), getattr(other, k)) for k in self.ARRAYS)
                and self.extra.keys() == other.extra.keys()
                and all(same(self.extra[k], other.extra[k]) and same(self.extra_valid[k], other.extra_valid[k])
                        for k in self.extra))

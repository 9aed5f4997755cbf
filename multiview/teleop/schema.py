"""The mvfuse stream message (protocol ``mvfuse``, schema version 1): one world-frame body per person.

Wire format (see ``docs/stream_schema.md``): a three-frame ZMQ multipart message

1. the topic, ``b"mvfuse"``;
2. a UTF-8 JSON header: scalars, per-person flags and a ``fields`` list
   (``name``, ``dtype``, ``shape``) describing the arrays;
3. the arrays' bytes, little-endian, concatenated in ``fields`` order.

JSON plus raw arrays keeps the format readable from any language without msgpack,
and exact: floats round-trip bit for bit (JSON scalars use ``repr``; arrays are raw
IEEE-754 ``f64``). Messages never hold NaN: :func:`encode` refuses them.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

FORMAT = "mvfuse-stream"
SCHEMA_VERSION = 1
TOPIC = b"mvfuse"

_DTYPES = {"f64": np.dtype("<f8"), "f32": np.dtype("<f4"), "i64": np.dtype("<i8")}
# name -> trailing shape per person (None = variable, taken from the data)
_PERSON_FIELDS: tuple[tuple[str, tuple[int | None, ...]], ...] = (
    ("root_position", (3,)),
    ("root_quat_wxyz", (4,)),
    ("transl", (3,)),
    ("joints", (24, 3)),
    ("body_pose", (21, 3)),
    ("betas", (None,)),
    ("view_weights", (None,)),
)


# Reasons a message is refused (:attr:`StreamFormatError.reason`), as listeners count them.
REASONS = ("frames", "topic", "header", "format", "version", "header_key", "time", "people", "publisher",
           "field", "dtype", "shape", "payload", "non_finite", "quaternion")
QUAT_TOL = 1e-6  # | |q| - 1 | a decoded root_quat_wxyz may be off by (f64 on the wire: 1e-15 when sent unit)
MAX_HEADER_BYTES = 1 << 16  # a real header is ~1 kB per person; anything far larger is garbage


class StreamFormatError(ValueError):
    """A stream message is malformed: names the header key or field at fault.

    ``reason`` is one of :data:`REASONS` (what a listener counts messages by).
    """

    def __init__(self, message: str, reason: str = "header") -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class PublisherId:
    """Who sends a stream: a random ``id`` drawn at start, the ``host`` name, the process
    ``pid`` and ``start_time`` (wall clock, s). A listener sees a restart, or another process
    on the same endpoint, as a new identity."""

    id: str
    host: str
    pid: int
    start_time: float

    @classmethod
    def new(cls) -> "PublisherId":
        return cls(secrets.token_hex(8), socket.gethostname(), os.getpid(), time.time())

    def describe(self) -> str:
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.start_time))
        return f"{self.id} (host {self.host}, pid {self.pid}, started {started})"

    def header(self) -> dict[str, object]:
        return {"id": self.id, "host": self.host, "pid": self.pid, "start_time": self.start_time}


@dataclass(frozen=True)
class PersonState:
    """One person's world-frame body in a stream message.

    Convention: world frame z up, metres; ``root_quat_wxyz`` is the SMPL root
    (pelvis) orientation in the world, ``WORLD_FROM_SMPL @ R_smpl``
    (see docs/conventions.md), scalar first.
    """

    person_id: int
    root_position: np.ndarray  # [3] m, world: the pelvis joint (J0(betas) + transl)
    root_quat_wxyz: np.ndarray  # [4] world-frame root orientation, wxyz, unit
    transl: np.ndarray  # [3] m, world: SMPL translation
    joints: np.ndarray  # [24, 3] m, world: SMPL joints
    body_pose: np.ndarray  # [21, 3] axis-angle, joints 1..21 relative to their parents
    betas: np.ndarray  # [S] shape coefficients of the body model
    view_weights: np.ndarray  # [C] fusion weight per camera (0 for unused views)
    single_view: bool = False  # only one camera contributed
    stale: bool = False  # no fresh fused frame: this is the last good pose, held
    blending: bool = False  # moving toward a new estimate at the per-tick bound (a jump was limited)

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(getattr(self, name), dtype=np.float64) for name, _ in _PERSON_FIELDS}


@dataclass(frozen=True)
class StreamMessage:
    """One published sample. Times: ``timestamp`` is the capture clock (s) of the pose;
    ``publish_time`` and ``source_time`` are host wall-clock seconds (``time.time()``):
    when it was sent and when the newest camera frame behind it arrived, so
    ``recv_time - source_time`` is the end-to-end age of the data. ``publisher``: who
    sent it (``None`` from a publisher that predates the field)."""

    seq: int
    timestamp: float
    publish_time: float
    source_time: float
    camera_names: tuple[str, ...]
    people: tuple[PersonState, ...] = field(default_factory=tuple)
    version: int = SCHEMA_VERSION
    publisher: PublisherId | None = None

    @property
    def stale(self) -> bool:
        return any(p.stale for p in self.people)

    @property
    def single_view(self) -> bool:
        return any(p.single_view for p in self.people)

    @property
    def blending(self) -> bool:
        return any(p.blending for p in self.people)

    def has_nan(self) -> bool:
        """True if any array or time is not finite (a correct publisher never sends one)."""
        times = np.array([self.timestamp, self.publish_time, self.source_time])
        return bool(not np.all(np.isfinite(times)) or any(
            not np.all(np.isfinite(a)) for p in self.people for a in p.arrays().values()))


def _check_person(p: PersonState, n_cams: int) -> None:
    for name, tail in _PERSON_FIELDS:
        a = np.asarray(getattr(p, name))
        want = tuple(n_cams if name == "view_weights" else s for s in tail)
        if a.ndim != len(want) or any(w is not None and w != g for w, g in zip(want, a.shape)):
            raise StreamFormatError(f"person {p.person_id} '{name}': expected shape {list(want)}, got {list(a.shape)}")
        if not np.all(np.isfinite(a)):
            raise StreamFormatError(f"person {p.person_id} '{name}': holds NaN or inf (never published)")


def encode(msg: StreamMessage) -> list[bytes]:
    """``StreamMessage`` -> the three multipart frames ``[topic, header, payload]``."""
    if not all(np.isfinite([msg.timestamp, msg.publish_time, msg.source_time])):
        raise StreamFormatError("message times must be finite")
    people = msg.people
    for p in people:
        _check_person(p, len(msg.camera_names))
    betas_dim = {int(np.asarray(p.betas).shape[0]) for p in people}
    if len(betas_dim) > 1:
        raise StreamFormatError(f"all people must have the same number of betas, got {sorted(betas_dim)}")
    S = betas_dim.pop() if betas_dim else 0
    fields, blobs = [], []
    for name, tail in _PERSON_FIELDS:
        variable = S if name == "betas" else len(msg.camera_names)
        shape = [len(people)] + [variable if s is None else s for s in tail]
        arr = (np.stack([np.asarray(getattr(p, name), dtype="<f8") for p in people]) if people
               else np.zeros(shape, dtype="<f8"))
        fields.append({"name": name, "dtype": "f64", "shape": shape})
        blobs.append(np.ascontiguousarray(arr, dtype="<f8").tobytes())
    header = {
        "format": FORMAT, "version": msg.version, "seq": int(msg.seq),
        "timestamp": float(msg.timestamp), "publish_time": float(msg.publish_time),
        "source_time": float(msg.source_time), "camera_names": list(msg.camera_names),
        "people": [{"id": int(p.person_id), "single_view": bool(p.single_view), "stale": bool(p.stale),
                    "blending": bool(p.blending)} for p in people],
        "fields": fields,
    }
    if msg.publisher is not None:
        header["publisher"] = msg.publisher.header()
    return [TOPIC, json.dumps(header, separators=(",", ":")).encode("utf-8"), b"".join(blobs)]


def decode(frames: Sequence[bytes]) -> StreamMessage:
    """The three multipart frames -> ``StreamMessage``.

    Every check a receiver needs is made here: exact topic, a JSON object header with
    each key of the right type, finite times, field dtypes and shapes as declared by the
    schema (``f64``, ``[P, ...]``), a payload of exactly the fields' size, finite arrays and
    unit root quaternions (within :data:`QUAT_TOL`). Fields the schema does not know are
    skipped (newer publishers may add some). :class:`StreamFormatError`, with its
    ``reason``, is the only exception malformed bytes raise.
    """
    try:
        return _decode(frames)
    except StreamFormatError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError, RecursionError, MemoryError) as exc:
        # A safety net: the checks below are meant to catch everything first.
        raise StreamFormatError(f"malformed message ({type(exc).__name__}: {str(exc)[:80]})", "header") from None


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _short(x: object) -> str:
    return repr(x)[:40]


def _header(head: bytes) -> dict:
    if len(head) > MAX_HEADER_BYTES:
        raise StreamFormatError(f"header has {len(head)} bytes, more than {MAX_HEADER_BYTES}", "header")
    try:
        h = json.loads(head.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise StreamFormatError(f"header is not JSON ({type(exc).__name__}: {str(exc)[:60]})", "header") from None
    if not isinstance(h, dict):
        raise StreamFormatError(f"header is a JSON {type(h).__name__}, expected an object", "header")
    if h.get("format") != FORMAT:
        raise StreamFormatError(f"header 'format' must be '{FORMAT}', got {_short(h.get('format'))}", "format")
    v = h.get("version")
    if not _is_int(v) or not 1 <= v <= SCHEMA_VERSION:
        raise StreamFormatError(f"header 'version' {_short(v)} is not one this mvfuse reads (1..{SCHEMA_VERSION})",
                                "version")
    for key, ok, want in (("seq", _is_int, "an integer"), ("timestamp", _is_number, "a number"),
                          ("publish_time", _is_number, "a number"), ("source_time", _is_number, "a number"),
                          ("camera_names", lambda x: isinstance(x, list) and all(isinstance(c, str) for c in x),
                           "a list of strings"),
                          ("people", lambda x: isinstance(x, list), "a list"),
                          ("fields", lambda x: isinstance(x, list), "a list")):
        if key not in h:
            raise StreamFormatError(f"header misses key '{key}'", "header_key")
        if not ok(h[key]):
            raise StreamFormatError(f"header '{key}' must be {want}, got {_short(h[key])}", "header_key")
    for key in ("timestamp", "publish_time", "source_time"):
        if not math.isfinite(h[key]):
            raise StreamFormatError(f"header '{key}' is {h[key]!r}, not a finite time", "time")
    return h


def _person_meta(h: dict) -> list[tuple[int, bool, bool, bool]]:
    out = []
    for i, meta in enumerate(h["people"]):
        if not isinstance(meta, dict) or not _is_int(meta.get("id")):
            raise StreamFormatError(f"header 'people'[{i}] must be an object with an integer 'id', got {_short(meta)}",
                                    "people")
        flags = [meta.get(k, False) for k in ("single_view", "stale", "blending")]
        if "single_view" not in meta or "stale" not in meta or not all(isinstance(f, bool) for f in flags):
            raise StreamFormatError(f"header 'people'[{i}]: 'single_view', 'stale' (and 'blending') must be "
                                    f"booleans, got {_short(meta)}", "people")
        out.append((meta["id"], *flags))
    ids = [m[0] for m in out]
    if len(set(ids)) != len(ids):
        raise StreamFormatError(f"header 'people' repeats an id: {ids}", "people")
    return out


def _publisher(h: dict) -> PublisherId | None:
    meta = h.get("publisher")
    if meta is None:
        return None
    if (not isinstance(meta, dict) or not isinstance(meta.get("id"), str) or not meta["id"]
            or not isinstance(meta.get("host"), str) or not _is_int(meta.get("pid"))
            or not _is_number(meta.get("start_time")) or not math.isfinite(meta["start_time"])):
        raise StreamFormatError(f"header 'publisher' must be {{id, host, pid, start_time}}, got {_short(meta)}",
                                "publisher")
    return PublisherId(meta["id"], meta["host"], meta["pid"], float(meta["start_time"]))


def _arrays(h: dict, payload: bytes, n_people: int) -> dict[str, np.ndarray]:
    known = dict(_PERSON_FIELDS)
    arrays: dict[str, np.ndarray] = {}
    offset = 0
    for k, f in enumerate(h["fields"]):
        if not (isinstance(f, dict) and isinstance(f.get("name"), str) and f.get("dtype") in _DTYPES
                and isinstance(f.get("shape"), list) and all(_is_int(s) and s >= 0 for s in f["shape"])):
            raise StreamFormatError(f"header 'fields'[{k}] must be {{name, dtype in {sorted(_DTYPES)}, shape: "
                                    f"non-negative ints}}, got {_short(f)}", "field")
        name, dt, shape = f["name"], _DTYPES[f["dtype"]], tuple(f["shape"])
        if name in arrays:
            raise StreamFormatError(f"field '{name}' appears twice", "field")
        if name in known:
            if f["dtype"] != "f64":
                raise StreamFormatError(f"field '{name}' is declared {f['dtype']}, the schema's is f64", "dtype")
            tail = known[name]
            want = [n_people, *(len(h["camera_names"]) if name == "view_weights" else s for s in tail)]
            if len(shape) != len(want) or any(w is not None and w != g for w, g in zip(want, shape)):
                want_s = ", ".join("S" if w is None else str(w) for w in want)
                raise StreamFormatError(f"field '{name}' has shape {list(shape)}, expected [{want_s}]", "shape")
        count = math.prod(shape)
        if offset + count * dt.itemsize > len(payload):
            raise StreamFormatError(f"payload of {len(payload)} bytes too short for field '{name}' {list(shape)}",
                                    "payload")
        if name in known:
            arrays[name] = np.frombuffer(payload, dtype=dt, count=count, offset=offset).reshape(shape).astype(np.float64)
        offset += count * dt.itemsize
    if offset != len(payload):
        raise StreamFormatError(f"payload has {len(payload) - offset} trailing bytes beyond its fields", "payload")
    missing = [n for n, _ in _PERSON_FIELDS if n not in arrays]
    if missing:
        raise StreamFormatError(f"fields {missing} missing", "field")
    for name, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise StreamFormatError(f"field '{name}' holds NaN or inf", "non_finite")
    if n_people:
        norm_err = float(np.max(np.abs(np.linalg.norm(arrays["root_quat_wxyz"], axis=-1) - 1.0)))
        if norm_err > QUAT_TOL:
            raise StreamFormatError(f"'root_quat_wxyz' is not unit (norm off by {norm_err:.2e} > {QUAT_TOL:g})",
                                    "quaternion")
    return arrays


def _decode(frames: Sequence[bytes]) -> StreamMessage:
    if len(frames) != 3:
        raise StreamFormatError(f"expected 3 frames [topic, header, payload], got {len(frames)}", "frames")
    topic, head, payload = (bytes(f) for f in frames)
    if topic != TOPIC:
        raise StreamFormatError(f"topic must be exactly {TOPIC!r}, got {topic[:32]!r}", "topic")
    h = _header(head)
    meta = _person_meta(h)
    publisher = _publisher(h)
    arrays = _arrays(h, payload, len(meta))
    people = tuple(PersonState(person_id=pid, single_view=single, stale=stale, blending=blending,
                               **{name: arrays[name][i] for name, _ in _PERSON_FIELDS})
                   for i, (pid, single, stale, blending) in enumerate(meta))
    return StreamMessage(seq=h["seq"], timestamp=float(h["timestamp"]), publish_time=float(h["publish_time"]),
                         source_time=float(h["source_time"]), camera_names=tuple(h["camera_names"]),
                         people=people, version=h["version"], publisher=publisher)

"""Offline multi-view reconstruction: a recorded capture in, world-frame body motion out.

Stages (see ``docs/reconstruction.md``):

1. **Open** the capture (:func:`multiview.capture.read_capture`; the packed layout is
   memory-mapped, so only the frames a chunk touches are read) and its rig; cameras whose
   names the rig lacks are left out and reported.
2. **Sync** (:mod:`multiview.sync`): with ``sync="auto"`` a constant clock offset per camera
   is estimated from the data and applied when it is at least half a frame and its cost
   minimum is distinct (:class:`multiview.sync.OffsetEstimate`); then all frames are laid on
   one uniform timeline.
3. **Fuse** the timeline in chunks of ``chunk_frames`` slots with
   :meth:`multiview.pipeline.FusionPipeline.fuse_batch`. Each finished chunk is written
   atomically to ``<work>/chunk_NNNNNN.npz``; ``<work>/manifest.json`` records a key of
   everything that determines the result (capture, rig, body, weights, settings), so a run
   that was interrupted resumes with the chunks already done and gives the identical result.
   Chunks are independent: ``workers > 1`` fuses them in local processes, and
   :mod:`multiview.reconstruct_ray` as Ray tasks.
4. **Track** identities over the whole timeline (:class:`multiview.association.Tracker`; tracks
   shorter than ``min_track_s`` merged into the track they continue or dropped,
   :func:`multiview.association.resolve_fragments`), **smooth** and fill short gaps (:mod:`multiview.smoothing`), and write the
   :class:`~multiview.result.Result` (never NaN; invalid frames are zeros with ``valid``
   False). Problems (bad frames, missing cameras, unmatched or disordered timestamps,
   long gaps) are reported once each with counts and stored in the result's metadata.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from calib.rig import Rig
from fusion_model.body import BodyModel
from fusion_model.checkpoint import DEFAULT, WEIGHTS_DIR, load_fusion_model
from fusion_model.fusion import FusionModel
from multiview.association import DEFAULT_MAX_COST, Rays, Tracker, resolve_fragments
from multiview.bridge import TopologyBridge
from multiview.capture import Capture, CaptureError, cameras_not_in_rig, read_capture
from multiview.capture.layout import packed_path
from multiview.pipeline import FrameArrays, FusedRows, FusionPipeline
from multiview.problem_log import MAX_PLACES, ProblemLog, frame_ranges
from multiview.result import Result
from multiview.smoothing import DEFAULT_MAX_GAP, DEFAULT_WINDOW_S, body_joints_fn, smooth_result
from multiview.sync import FrameMatch, estimate_offsets, match_frames

WORK_FORMAT = "mvfuse-reconstruct-work-2"  # 2: chunk files name the places of their problems
SYNC_MODES = ("auto", "timestamps")


def result_path(out: str | Path) -> Path:
    """The file a result written to ``out`` lands in: ``out`` itself when it ends in ``.npz``, else
    ``out`` + ``.npz`` (what ``numpy.savez`` does; reports give this path, never the one asked)."""
    out = Path(out)
    return out if out.name.endswith(".npz") else out.with_name(out.name + ".npz")


def default_work_dir(out: str | Path) -> Path:
    """The chunk folder of a result written to ``out``: ``<result>.work`` beside it."""
    res = result_path(out)
    return res.with_name(res.name + ".work")


class ReconstructError(ValueError):
    """A capture that cannot be reconstructed (no usable camera, no rig); names the file."""


@dataclass(frozen=True)
class ReconstructConfig:
    """Settings of a reconstruction (all of them enter the resume key).

    Attributes:
        chunk_frames: timeline slots per chunk (memory and resume granularity).
        fps: timeline rate; default the slowest camera's.
        sync: ``"auto"`` (estimate clock offsets from the data) or ``"timestamps"`` (trust them).
        max_offset_s: offsets searched in ``[-max_offset_s, max_offset_s]``.
        max_cost: association threshold, metres.
        track_distance: metres a person may move between frames and keep its id.
        track_missing_s: seconds an unseen person keeps its id.
        min_track_s: seconds of frames a track needs to be a person (capped at half the timeline, so
            a short recording keeps its people); shorter fragments are merged into the track they
            continue or dropped as spurious, and reported (:func:`multiview.association.resolve_fragments`).
        smooth_window_s: smoothing window in seconds (0: no smoothing; gaps are still filled).
        max_gap: longest gap (frames) filled by interpolation.
        batch_size: people per network call.
        cameras: use only these cameras (default: every capture camera the rig has).
    """

    chunk_frames: int = 512
    fps: float | None = None
    sync: str = "auto"
    max_offset_s: float = 1.0
    max_cost: float = DEFAULT_MAX_COST
    track_distance: float = 0.6
    track_missing_s: float = 1.0
    min_track_s: float = 0.5
    smooth_window_s: float = DEFAULT_WINDOW_S
    max_gap: int = DEFAULT_MAX_GAP
    batch_size: int = 4096
    cameras: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.sync not in SYNC_MODES:
            raise ValueError(f"sync must be one of {SYNC_MODES}, got '{self.sync}'")
        if self.chunk_frames < 1:
            raise ValueError(f"chunk_frames must be >= 1, got {self.chunk_frames}")
        if not self.min_track_s >= 0:
            raise ValueError(f"min_track_s must be >= 0 seconds, got {self.min_track_s}")


@dataclass
class ReconstructionReport:
    """What a reconstruction did.

    Attributes:
        result: the reconstruction.
        path: where it was written (``None`` if not written).
        problems: one line per kind of problem, with counts.
        offsets: camera -> clock offset applied, seconds.
        chunks, chunks_reused: chunks in the run, and how many came from an earlier run.
        fuse_seconds: wall time of the fusion stage in this run (excludes reading the capture).
        frames_fused: timeline slots fused in this run.
    """

    result: Result
    path: Path | None
    problems: list[str]
    offsets: dict[str, float]
    chunks: int
    chunks_reused: int
    fuse_seconds: float
    frames_fused: int

    def summary(self) -> dict[str, object]:
        r = self.result
        return {
            "result": str(self.path) if self.path else None, "frames": r.num_frames, "people": r.num_people,
            "cameras": list(r.camera_names), "fps": r.fps, "offsets_s": self.offsets,
            "valid_person_frames": int(r.valid.sum()), "single_view_person_frames": int((r.valid & r.single_view).sum()),
            "filled_person_frames": int(r.filled.sum()), "chunks": self.chunks, "chunks_reused": self.chunks_reused,
            "fuse_seconds": round(self.fuse_seconds, 3),
            "fused_frames_per_s": round(self.frames_fused / self.fuse_seconds, 1) if self.fuse_seconds > 0 else None,
            "problems": self.problems,
        }


def _file_digest(path: Path, h: "hashlib._Hash") -> None:
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)


def _weights_path(model: str | Path) -> Path:
    p = WEIGHTS_DIR / DEFAULT if str(model) == DEFAULT else Path(model)
    if p.is_dir():
        p = p / "model"
    return p.with_suffix(".safetensors")


@dataclass
class Models:
    """What a reconstruction loads once: the body model, the fusion weights and the topology bridge."""

    body: BodyModel
    fusion: FusionModel
    bridge: TopologyBridge


def load_models(capture: Capture, *, body: str | Path | None = None, model: str | Path = DEFAULT,
                mhr_mapping: str | Path | None = None, mhr_mesh: str | Path | None = None,
                runtime: str = "torch") -> Models:
    """Body model, fusion weights (run by ``runtime``: ``fusion_model.graph_runtime.with_runtime``) and
    the topology bridge the capture's predictions need."""
    from fusion_model.graph_runtime import with_runtime

    fusion = with_runtime(load_fusion_model(model, body), runtime)
    bm = fusion.body
    meta = capture.meta
    where = f"{capture.root}/capture.toml" if capture.root else "capture"
    if meta.topology == "body":
        n = meta.num_vertices or bm.num_vertices
        if n != bm.num_vertices:
            raise ReconstructError(f"{where}: topology 'body' with {n} vertices, but the body model "
                                   f"({bm.kind}) has {bm.num_vertices}; pass --body with the model it was made for")
        bridge = TopologyBridge.identity(bm.num_vertices)
    else:
        from multiview.bridge import BridgeError, mhr_bridge_for

        try:  # the shipped MHR -> stand-in map for the stand-in; the given map (MHR -> SMPL) otherwise
            bridge = mhr_bridge_for(bm, mhr_mapping, mhr_mesh)
        except BridgeError as exc:
            raise ReconstructError(f"{where}: predictions are MHR meshes; {exc}") from None
    return Models(bm, fusion, bridge)


class Reconstruction:
    """One capture's reconstruction, planned into resumable chunks (see module doc).

    Args:
        capture_dir: the capture directory.
        out: the result file to write (``.npz`` is appended when it does not end so; :func:`result_path`).
        rig: a rig file overriding the capture's (any format ``calib.io.load_rig`` reads).
        body: body model file (default: the one the weights were trained for, the stand-in).
        model: fusion weights (``"default"``: the shipped weights).
        config: :class:`ReconstructConfig`.
        work_dir: chunk folder (default ``<out>.work``); kept on failure for resuming.
        mhr_mapping, mhr_mesh: MHR -> body bridge assets for MHR-topology captures (``None``: the
            shipped MHR -> stand-in map, which fits the stand-in only; SMPL needs mhr2smpl_mapping.npz).
        offsets: camera -> known clock offset (seconds, added to its timestamps); skips the
            estimation of ``sync="auto"``.
        mmap: packed captures: memory-map (bounded memory, frames read as chunks need them);
            ``False`` reads everything up front.
        prepare_work: check (and if stale, clear) and create the chunk folder; ``False`` for a
            worker that only computes chunks (:meth:`compute_chunk`) for a driver that writes them.
        model_cache: a dict shared by the reconstructions of one run: models loaded once per
            (body, weights, bridge) instead of once per capture (read-only use; files must not change
            during the run).
    """

    def __init__(self, capture_dir: str | Path, out: str | Path, *, rig: str | Path | None = None,
                 body: str | Path | None = None, model: str | Path = DEFAULT,
                 config: ReconstructConfig = ReconstructConfig(), work_dir: str | Path | None = None,
                 mhr_mapping: str | Path | None = None, mhr_mesh: str | Path | None = None,
                 offsets: dict[str, float] | None = None, mmap: bool = True, progress: bool = False,
                 runtime: str = "torch", prepare_work: bool = True, model_cache: dict | None = None) -> None:
        self.args = dict(capture_dir=str(capture_dir), out=str(out), rig=None if rig is None else str(rig),
                         body=None if body is None else str(body), model=str(model), runtime=runtime, config=config,
                         work_dir=None if work_dir is None else str(work_dir),
                         mhr_mapping=None if mhr_mapping is None else str(mhr_mapping),
                         mhr_mesh=None if mhr_mesh is None else str(mhr_mesh), offsets=offsets)
        self.config = config
        self.out = result_path(out)
        self.work = Path(work_dir) if work_dir is not None else default_work_dir(self.out)
        self.notes: list[str] = []  # problems whose line carries its own counts
        self.log = ProblemLog()  # problems counted here, with the file and frame of the first few
        self.capture = read_capture(capture_dir, mmap=mmap, load_rig=rig is None, progress=progress)
        self.rig = self._rig(rig)
        # One process reconstructing many captures (Ray's driver and workers) loads each model once.
        mkey = (self.args["body"], self.args["model"], runtime, self.args["mhr_mapping"], self.args["mhr_mesh"],
                self.capture.meta.topology, self.capture.meta.num_vertices)
        if model_cache is not None and mkey in model_cache:
            self.models = model_cache[mkey]
        else:
            self.models = load_models(self.capture, body=body, model=model, mhr_mapping=mhr_mapping, mhr_mesh=mhr_mesh,
                                      runtime=runtime)
            if model_cache is not None:
                model_cache[mkey] = self.models
        self.pipeline = FusionPipeline(self.rig, self.models.fusion, self.models.bridge,
                                       max_cost=config.max_cost, batch_size=config.batch_size)
        for b in self.capture.bad:
            where = self._relative(b.file) + ("" if b.frame is None else f" frame {b.frame}")
            self.log.add(f"camera '{b.camera}': unusable prediction ({b.key or 'file'}: {b.reason})", 1, [where])
        self.match = self._sync(offsets)
        self.notes.extend(self.match.problems())
        T = self.match.num_frames
        self.num_chunks = (T + config.chunk_frames - 1) // config.chunk_frames
        self.key = self._key()
        if prepare_work:  # False on a worker that only computes chunks for a driver that writes them
            self._prepare_work()

    # ------------------------------------------------------------------ setup
    def _relative(self, path: str | Path) -> str:
        """``path`` relative to the capture folder when inside it (shorter problem lines), else as given."""
        root = self.capture.root
        if root is not None:
            try:
                return str(Path(path).resolve().relative_to(root.resolve()))
            except ValueError:
                pass
        return str(path)

    def _rig(self, rig: str | Path | None) -> Rig:
        from calib.io import load_rig

        cap = self.capture
        where = f"{cap.root}/capture.toml"
        full = load_rig(rig) if rig is not None else cap.rig
        if full is None:
            raise ReconstructError(f"{where}: the capture names no rig (key 'rig'); pass --rig RIG "
                                   "(calibrated reconstruction needs the cameras' poses)")
        # One policy for the capture's own rig and --rig: cameras it lacks are left out, and said so.
        rig_file = str(rig) if rig is not None else str(cap.root / str(cap.meta.rig))
        names = [n for n in cap.camera_names if n in full.names]
        if self.config.cameras is not None:
            unknown = [n for n in self.config.cameras if n not in names]
            if unknown:
                raise ReconstructError(f"{where}: cameras {unknown} asked for are not in both the capture "
                                       f"{cap.camera_names} and the rig {full.names}")
            names = [n for n in names if n in self.config.cameras]
        for n in cameras_not_in_rig(cap.camera_names, full):
            self.notes.append(f"camera '{n}': not in the rig {rig_file} (it has {full.names}); its "
                              f"{cap.tracks[n].num_frames} frame(s) left out")
        if not names:
            raise ReconstructError(f"{where}: none of the capture's cameras {cap.camera_names} is in the rig "
                                   f"{rig or cap.meta.rig} (it has {full.names}); check the camera names")
        return full.subset(names)

    def _times(self) -> dict[str, np.ndarray]:
        return {n: np.asarray(self.capture.tracks[n].timestamps, dtype=np.float64) for n in self.rig.names}

    def _sync(self, known: dict[str, float] | None) -> FrameMatch:
        cfg = self.config
        times = self._times()
        offsets = {n: float((known or {}).get(n, 0.0)) for n in times}
        if known is None and cfg.sync == "auto" and len(times) > 1:
            rays = {}
            for c, n in enumerate(self.rig.names):
                tr = self.capture.tracks[n]
                pick = np.unique(np.linspace(0, tr.num_frames - 1, min(300, tr.num_frames)).astype(np.int64))
                pts, valid = self._read(n, pick)
                sub, v = self.pipeline.subsample(c, pts, valid)
                per_frame = self.pipeline.anchor_rays(c, sub, v)
                # Frames not sampled see nobody: they do not vote.
                cam = self.rig[c]
                empty = Rays(cam.center, np.zeros((0, 1, 3)), np.zeros((0, 3)))
                full = [empty] * tr.num_frames
                for k, i in enumerate(pick):
                    full[i] = per_frame[k]
                rays[n] = full
            est = estimate_offsets(times, rays, max_offset_s=cfg.max_offset_s)
            period = 1.0 / match_frames(times).fps
            for n in times:
                o = est.offsets[n]
                if abs(o) >= 0.5 * period and est.distinct[n]:
                    offsets[n] = o
                    self.notes.append(f"camera '{n}': clock offset {o * 1e3:+.1f} ms found from the data (applied)")
        self.offsets = offsets
        return match_frames(times, fps=cfg.fps, offsets=offsets)

    def _key(self) -> str:
        h = hashlib.sha256()
        cap = self.capture
        h.update(json.dumps({"cfg": asdict(self.config), "cams": self.rig.names, "offsets": self.offsets},
                            sort_keys=True, default=str).encode())
        if cap.root is not None:
            _file_digest(cap.root / "capture.toml", h)
        for n in self.rig.names:
            tr = cap.tracks[n]
            h.update(np.ascontiguousarray(tr.timestamps).tobytes())
            h.update(np.ascontiguousarray(tr.valid).tobytes())
            # The bytes of one frame in 64 (sampled) stand in for the predictions' content.
            for i in np.unique(np.linspace(0, tr.num_frames - 1, min(64, tr.num_frames)).astype(np.int64)):
                h.update(np.ascontiguousarray(tr.vertices[i]).tobytes())
                h.update(np.ascontiguousarray(tr.cam_t[i]).tobytes())
        for cam in self.rig:
            h.update(np.concatenate([cam.K.ravel(), cam.dist, cam.R.ravel(), cam.t]).tobytes())
        h.update(self.models.body.fingerprint.encode())
        w = _weights_path(self.args["model"])
        if w.exists():
            _file_digest(w, h)
        h.update(self.models.bridge.name.encode())
        return h.hexdigest()[:32]

    def _prepare_work(self) -> None:
        manifest = self.work / "manifest.json"
        if manifest.exists():
            try:
                old = json.loads(manifest.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError):
                old = {}
            if old.get("key") != self.key or old.get("format") != WORK_FORMAT:
                shutil.rmtree(self.work)
        self.work.mkdir(parents=True, exist_ok=True)
        if not manifest.exists():
            doc = {"format": WORK_FORMAT, "key": self.key, "chunks": self.num_chunks,
                   "chunk_frames": self.config.chunk_frames, "capture": self.args["capture_dir"],
                   "cameras": self.rig.names, "frames": self.match.num_frames}
            tmp = manifest.with_suffix(".tmp")
            tmp.write_text(json.dumps(doc, indent=1))
            os.replace(tmp, manifest)

    def problems(self) -> list[str]:
        """Every problem met so far, one line each, with counts and the file and frame of the first few."""
        return list(dict.fromkeys(self.notes)) + self.log.lines()

    # ----------------------------------------------------------------- chunks
    def chunk_path(self, i: int) -> Path:
        return self.work / f"chunk_{i:06d}.npz"

    def pending(self) -> list[int]:
        """Chunks not finished yet (by this or an earlier, interrupted run)."""
        return [i for i in range(self.num_chunks) if not self.chunk_path(i).exists()]

    def _read(self, camera: str, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frames ``frames`` (-1: none) of a camera -> camera-frame points ``[n, P, len(source_ids), 3]``
        of the source vertices the pipeline reads, and ``[n, P]`` valid."""
        tr = self.capture.tracks[camera]
        frames = np.asarray(frames, dtype=np.int64)
        have = frames >= 0
        ids = self.pipeline.source_ids  # only the vertices the network reads
        P = tr.num_persons
        pts = np.zeros((len(frames), P, len(ids), 3), np.float32)
        valid = np.zeros((len(frames), P), bool)
        if have.any():
            rows = frames[have]
            # One gather of just the needed vertices (memory-mapped or not), not whole frames.
            v = np.asarray(tr.vertices[np.ix_(rows, np.arange(P), ids)], dtype=np.float32)
            pts[have] = v + np.asarray(tr.cam_t[rows], np.float32)[:, :, None]
            valid[have] = np.asarray(tr.valid[rows])
        return pts, valid

    def _camera_file(self, camera: str) -> str:
        """Where a camera's predictions live, relative to the capture (for problem lines)."""
        if self.capture.meta.layout == "packed" and self.capture.root is not None:
            return self._relative(packed_path(self.capture.root, camera))
        return f"cameras/{camera}"

    def run_chunk(self, i: int) -> Path:
        """Fuse chunk ``i`` and write its file atomically; returns the path."""
        return self.write_chunk(i, self.compute_chunk(i))

    def chunk_frames(self, i: int) -> int:
        """Timeline slots in chunk ``i`` (the last one may be short)."""
        cs = self.config.chunk_frames
        return min((i + 1) * cs, self.match.num_frames) - i * cs

    def plan(self) -> tuple[list[int], int, int]:
        """``(chunks still to fuse, chunks reused from an earlier run, frames still to fuse)``."""
        todo = self.pending()
        return todo, self.num_chunks - len(todo), sum(self.chunk_frames(i) for i in todo)

    def write_chunk(self, i: int, arrays: dict[str, np.ndarray]) -> Path:
        """Write chunk ``i``'s arrays (from :meth:`compute_chunk`) atomically; returns the path."""
        path = self.chunk_path(i)
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
        return path

    def compute_chunk(self, i: int) -> dict[str, np.ndarray]:
        """Fuse chunk ``i``: the arrays of its chunk file (start slot, fused rows, problems)."""
        cs = self.config.chunk_frames
        a, b = i * cs, min((i + 1) * cs, self.match.num_frames)
        log = ProblemLog()
        pts, valid = [], []
        for c, n in enumerate(self.rig.names):
            rows = self.match.index[a:b, c]
            p, v = self._read(n, rows)
            # Dropped here rather than by the pipeline so that the line names the file and frame.
            bad = v & ~np.isfinite(p.reshape(*v.shape, -1)).all(axis=-1)
            if bad.any():
                ids = self.capture.tracks[n].frame_ids[rows[bad.any(axis=1)]]
                log.add(f"camera '{n}': detections with NaN/inf points (dropped)", int(bad.sum()),
                        [f"{self._camera_file(n)} frame {f}" for f in ids[:MAX_PLACES]])
                v &= ~bad
                p[bad] = 0.0
            pts.append(p)
            valid.append(v)
        before = Counter(self.pipeline.report.counts)
        fused = self.pipeline.fuse_batch(FrameArrays(pts, valid))
        for what, count in (self.pipeline.report.counts - before).items():
            log.add(what, count)
        return {"start": np.int64(a), **log.to_arrays(), **fused.to_arrays()}

    def run(self, *, workers: int = 1, progress: bool = True) -> tuple[int, float, int]:
        """Fuse every pending chunk; returns (chunks reused, fusion seconds, frames fused).

        ``workers > 1`` fuses chunks in that many local processes, each with
        ``cores / workers`` torch threads.
        """
        todo, reused, frames = self.plan()
        bar = tqdm(total=self.match.num_frames, initial=self.match.num_frames - frames, unit="frame",
                   desc="reconstruct", disable=not progress, leave=False)
        t0 = time.perf_counter()
        if workers <= 1 or len(todo) <= 1:
            for i in todo:
                self.run_chunk(i)
                bar.update(self.chunk_frames(i))
        else:
            threads = max(1, (os.cpu_count() or 1) // workers)
            with ProcessPoolExecutor(workers, initializer=_worker_init, initargs=(self.worker_args(), threads)) as pool:
                for i in pool.map(_worker_chunk, todo):
                    bar.update(self.chunk_frames(i))
        bar.close()
        return reused, time.perf_counter() - t0, frames

    def worker_args(self) -> dict:
        """Keyword arguments that rebuild this reconstruction elsewhere (another process or machine)
        without estimating the clock offsets again: the same chunks, the same key."""
        return {**self.args, "offsets": self.offsets}

    def report(self, result: Result, problems: list[str], reused: int, seconds: float,
               frames: int) -> "ReconstructionReport":
        return ReconstructionReport(result, self.out, problems, self.offsets, self.num_chunks, reused, seconds, frames)

    # ----------------------------------------------------------------- finish
    def load_rows(self) -> FusedRows:
        """All chunks' rows, in timeline order (every chunk must be done)."""
        missing = self.pending()
        if missing:
            raise ReconstructError(f"{self.work}: chunks {missing[:5]}{'...' if len(missing) > 5 else ''} not done")
        parts, starts = [], []
        for i in range(self.num_chunks):
            with np.load(self.chunk_path(i)) as z:
                parts.append(FusedRows(**{f: z[f] for f in FusedRows.FIELDS}))
                starts.append(int(z["start"]))
                self.log.merge(ProblemLog.from_arrays(z))
        return FusedRows.concat(parts, starts)

    def assemble(self, rows: FusedRows) -> Result:
        """Track identities over the timeline and lay the rows into a (raw, unsmoothed) :class:`Result`."""
        cfg = self.config
        ts = self.match.timestamps
        tracker = Tracker(max_distance=cfg.track_distance, max_missing_s=cfg.track_missing_s)
        FusionPipeline.track(rows, ts, tracker, self.rig)
        rows = self._resolve_fragments(rows)
        ids = np.unique(rows.person_id)
        P, T, C, S = len(ids), self.match.num_frames, len(self.rig), self.models.body.num_betas
        col = np.searchsorted(ids, rows.person_id)
        z = np.zeros
        valid, single = z((P, T), bool), z((P, T), bool)
        go, bp, betas = z((P, T, 3), np.float32), z((P, T, 21, 3), np.float32), z((P, T, S), np.float32)
        transl, joints, vw = z((P, T, 3), np.float32), z((P, T, 24, 3), np.float32), z((P, T, C), np.float32)
        f = rows.frame
        valid[col, f] = True
        single[col, f] = (rows.detections >= 0).sum(axis=1) == 1
        go[col, f], bp[col, f], betas[col, f] = rows.global_orient, rows.body_pose, rows.betas
        transl[col, f], joints[col, f], vw[col, f] = rows.transl, rows.joints, rows.view_weights
        empty = int((~valid.any(axis=0)).sum())
        if empty:
            self.notes.append(f"{empty} of {T} frame(s) with nobody seen by any camera")
        body = self.models.body
        meta = {"capture": self.args["capture_dir"], "model": self.args["model"], "key": self.key,
                "offsets_s": json.dumps(self.offsets)}
        return Result(ts, tuple(self.rig.names), ids.astype(np.int64), valid, single, go, bp, betas, transl,
                      joints, vw, body.kind, body.fingerprint, float(self.match.fps), meta)

    def min_track_frames(self) -> int:
        """Rows a track needs to be a person: ``min_track_s`` at the timeline rate, at most half the timeline."""
        n = int(np.ceil(self.config.min_track_s * self.match.fps - 1e-9))
        return max(1, min(n, self.match.num_frames // 2))

    def _resolve_fragments(self, rows: FusedRows) -> FusedRows:
        """Merge tracks shorter than :meth:`min_track_frames` into the track they continue, or drop them."""
        cfg, fps = self.config, float(self.match.fps)
        need = self.min_track_frames()
        ids, frag = resolve_fragments(rows.person_id, rows.frame, rows.joints[:, 0],
                                      FusionPipeline.ray_origins(rows, self.rig), min_frames=need,
                                      max_distance=cfg.track_distance,
                                      max_gap_frames=int(round(cfg.track_missing_s * fps)))
        short = f"shorter than {need} frame(s) ({need / fps:.2f} s, --min-track)"
        if frag.merged:
            n = int(np.isin(rows.person_id, list(frag.merged)).sum())
            pairs = ", ".join(f"{a}->{b}" for a, b in list(frag.merged.items())[:5])
            self.notes.append(f"{len(frag.merged)} track(s) {short} merged into the track they continue "
                              f"({n} person-frame(s); ids {pairs}{', ...' if len(frag.merged) > 5 else ''})")
        if frag.dropped:
            drop = ids < 0
            where = frame_ranges(rows.frame[drop])
            self.notes.append(f"{len(frag.dropped)} track(s) {short} dropped as spurious: {int(drop.sum())} "
                              f"person-frame(s) that duplicate or lie apart from every person (timeline frames "
                              f"{', '.join(where[:5])}{', ...' if len(where) > 5 else ''})")
            rows = FusedRows(**{f: getattr(rows, f)[~drop] for f in FusedRows.FIELDS})
            ids = ids[~drop]
        rows.person_id[:] = ids
        return rows

    def finish(self, *, keep_work: bool = False, write: bool = True) -> tuple[Result, list[str]]:
        """Track, smooth, write the result; returns it and the problems (one line each, with counts)."""
        raw = self.assemble(self.load_rows())
        result, report = smooth_result(raw, body_joints_fn(self.models.body), window_s=self.config.smooth_window_s,
                                       max_gap=self.config.max_gap)
        self.notes.extend(report.problems(result.fps))
        if report.filled_frames:
            self.notes.append(f"{report.filled_frames} person-frame(s) in short gaps filled by interpolation")
        problems = self.problems()
        result = replace(result, metadata={**result.metadata, "problems": json.dumps(problems)})
        if write:
            result.save(self.out)
            if not keep_work:
                shutil.rmtree(self.work, ignore_errors=True)
        return result, problems


_WORKER: Reconstruction | None = None


def _worker_init(args: dict, threads: int) -> None:
    global _WORKER
    torch.set_num_threads(threads)
    _WORKER = Reconstruction(**args)


def _worker_chunk(i: int) -> int:
    if _WORKER is None:
        raise RuntimeError("reconstruction worker used before its initializer ran")
    _WORKER.run_chunk(i)
    return i


def reconstruct(capture_dir: str | Path, out: str | Path, *, rig: str | Path | None = None,
                body: str | Path | None = None, model: str | Path = DEFAULT,
                config: ReconstructConfig = ReconstructConfig(), workers: int = 1, progress: bool = True,
                keep_work: bool = False, mhr_mapping: str | Path | None = None,
                mhr_mesh: str | Path | None = None, runtime: str = "torch") -> ReconstructionReport:
    """Reconstruct one capture into ``out`` (see module doc); resumes an interrupted run."""
    rec = Reconstruction(capture_dir, out, rig=rig, body=body, model=model, config=config,
                         mhr_mapping=mhr_mapping, mhr_mesh=mhr_mesh, progress=progress, runtime=runtime)
    reused, seconds, frames = rec.run(workers=workers, progress=progress)
    result, problems = rec.finish(keep_work=keep_work)
    return rec.report(result, problems, reused, seconds, frames)


def failure(capture: str | Path, out: str | Path, exc: BaseException) -> dict:
    """The summary of a capture that failed: its folder, the result it did not write, the reason."""
    return {"capture": str(capture), "result": None, "intended_result": str(result_path(out)),
            "error": f"{type(exc).__name__}: {exc}"}


def _one(job: tuple[str, str, dict]) -> dict:
    capture_dir, out, kw = job
    try:
        return {"capture": capture_dir, **reconstruct(capture_dir, out, progress=False, **kw).summary()}
    except Exception as exc:  # noqa: BLE001 - one bad recording must not stop the others; its reason is reported
        return failure(capture_dir, out, exc)


def result_paths(captures: Sequence[str | Path], out_dir: str | Path) -> list[Path]:
    """``out_dir/<capture folder name>.npz`` per capture; refuses names that would collide."""
    names = [Path(c).resolve().name for c in captures]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"captures share folder names {dupes}: their results would collide in {out_dir}")
    return [Path(out_dir) / f"{n}.npz" for n in names]


def reconstruct_many(captures: Sequence[str | Path], out_dir: str | Path, *, workers: int = 1,
                     **kwargs: object) -> list[dict]:
    """Reconstruct several captures into ``out_dir/<capture name>.npz``, ``workers`` at a time (local processes).

    Returns each run's :meth:`ReconstructionReport.summary` (plus ``capture``), in the order given;
    a capture that failed gives :func:`failure`'s dict (``error``: the reason) and the others go on.
    """
    jobs = [(str(c), str(o), dict(kwargs)) for c, o in zip(captures, result_paths(captures, out_dir))]
    if workers <= 1:
        return [_one(j) for j in jobs]
    with ProcessPoolExecutor(workers, initializer=torch.set_num_threads,
                             initargs=(max(1, (os.cpu_count() or 1) // workers),)) as pool:
        return list(pool.map(_one, jobs))


__all__ = ["ReconstructConfig", "ReconstructionReport", "Reconstruction", "ReconstructError", "reconstruct",
           "reconstruct_many", "load_models", "Models", "CaptureError", "result_path", "result_paths",
           "default_work_dir", "failure"]

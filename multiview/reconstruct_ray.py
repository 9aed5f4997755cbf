"""Offline reconstruction on Ray: every capture's pending chunks as Ray tasks (``--executor ray[:ADDRESS]``).

The driver (the process running ``mvfuse reconstruct``) opens each capture, estimates its clock
offsets and plans its chunks exactly as a local run does (:class:`multiview.reconstruct.Reconstruction`:
same chunks, same resume key), then submits one Ray task per chunk not done yet. It opens the next
capture while fewer than four tasks per cluster CPU are in flight, so it holds only a few captures
open at a time however many are given, and loads each model once. A task rebuilds
that capture's reconstruction on its worker from :meth:`Reconstruction.worker_args` (the driver's
offsets, so no second estimate; kept per worker process, so a worker opens a capture once), fuses
its chunk with ``threads`` torch threads and returns the chunk's arrays. The driver writes each
chunk file as it arrives, so the resume state lies beside the result whichever worker computed
it; when a capture's chunks are all in, the driver tracks, smooths and writes its result. A task
that raises fails its capture (reported with the reason, its other tasks cancelled); the other
captures finish.

Results equal the local executor's bit for bit when both fuse with the same number of torch
threads (a task uses ``threads``, default 1; ``OMP_NUM_THREADS=1 mvfuse reconstruct ...`` locally):
float32 sums follow the thread count, otherwise they agree to float32 rounding (about 1e-7 m).

On a cluster, captures and results must be at the same paths on every node (a shared
filesystem), and every node needs mvfuse installed (``pip install mvfuse[ray]`` in its image).
"""

from __future__ import annotations

import socket
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from multiview.reconstruct import Reconstruction, ReconstructError, failure, result_path, result_paths

EXECUTORS = "local | ray | ray:ADDRESS"
LOCAL_OBJECT_STORE_BYTES = 256 * 2**20  # chunk results are small (a 512-frame chunk of 2 people: ~0.4 MB)
WORKER_CACHE = 2  # reconstructions a worker process keeps open (a capture's chunks arrive together)


class ExecutorError(ValueError):
    """An ``--executor`` that cannot be used (unknown name, Ray not installed)."""


def parse_executor(text: str) -> tuple[str, str | None]:
    """``"local"`` -> ``("local", None)``; ``"ray"`` -> ``("ray", None)`` (a local Ray started here);
    ``"ray:ADDRESS"`` -> ``("ray", ADDRESS)`` (an existing cluster, e.g. ``ray:auto`` or ``ray://head:10001``)."""
    if text == "local":
        return "local", None
    if text == "ray":
        return "ray", None
    if text.startswith("ray:") and len(text) > 4:
        return "ray", text[4:]
    raise ExecutorError(f"--executor must be {EXECUTORS}, got '{text}'")


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast on a ``HOST:PORT`` with nothing listening (``ray.init`` would retry for minutes).

    ``auto`` and ``ray://`` addresses are left to Ray, which fails quickly on them.
    """
    if address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ExecutorError(f"--executor ray:{address}: expected ray:HOST:PORT, ray:auto or ray:ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ExecutorError(f"--executor ray:{address}: nothing answers there ({exc}); start a cluster "
                            "('ray start --head', 'ray up') or check the address") from None


def import_ray() -> Any:
    """The ``ray`` module, imported only when asked for; a clear error when it is not installed."""
    try:
        import ray
    except ImportError as exc:
        raise ExecutorError(f"the Ray executor needs Ray, which is not installed ({exc}): "
                            "pip install 'mvfuse[ray]'") from None
    return ray


_OPEN: "OrderedDict[str, Reconstruction]" = OrderedDict()  # per worker process: key -> reconstruction
_MODELS: dict = {}  # per worker process: models loaded once for every capture it sees


def _chunk_task(args: dict, key: str, i: int, threads: int) -> dict[str, np.ndarray]:
    """Ray task body: fuse chunk ``i`` of the reconstruction ``args`` describes (resume key ``key``)."""
    torch.set_num_threads(threads)
    rec = _OPEN.get(key)
    if rec is None:
        rec = Reconstruction(**args, prepare_work=False, model_cache=_MODELS)
        if rec.key != key:
            raise ReconstructError(f"{args['capture_dir']}: this worker sees another capture, rig or weights "
                                   f"(resume key {rec.key}) than the driver ({key}); every node must see the same "
                                   "files at the same paths")
        _OPEN[key] = rec
        while len(_OPEN) > WORKER_CACHE:
            _OPEN.popitem(last=False)
    _OPEN.move_to_end(key)
    return rec.compute_chunk(i)


@dataclass
class _Job:
    """One capture in flight on the driver."""

    capture: str
    out: Path
    rec: Reconstruction | None = None
    todo: set[int] = field(default_factory=set)
    reused: int = 0
    frames: int = 0
    started: float = 0.0
    summary: dict | None = None


def _cause(exc: BaseException) -> BaseException:
    """The task's own exception inside Ray's wrapper (``RayTaskError.cause``), else ``exc``."""
    return getattr(exc, "cause", None) or exc


def reconstruct_on_ray(captures: Sequence[str | Path], out: str | Path, *, address: str | None = None,
                       num_cpus: int | None = None, threads: int = 1, progress: bool = True,
                       keep_work: bool = False, **kwargs: Any) -> list[dict]:
    """Reconstruct ``captures`` with their chunks as Ray tasks (see module doc).

    Args:
        captures: capture folders.
        out: the result file for one capture; the results folder (``<capture name>.npz``) for several.
        address: an existing Ray cluster (``"auto"``, ``"ray://head:10001"``); ``None``: start a local
            Ray for this run (``num_cpus`` CPUs, default all) and stop it afterwards. When Ray is
            already initialised in this process, that session is used.
        threads: torch threads (and Ray CPUs) per chunk task.
        progress: one progress bar over the frames of all captures.
        keep_work: keep each ``<result>.work`` chunk folder after success.
        kwargs: :class:`~multiview.reconstruct.Reconstruction` arguments (rig, body, model, config, ...).

    Returns:
        per capture, in the order given: its summary (:meth:`ReconstructionReport.summary` plus
        ``capture``), or :func:`~multiview.reconstruct.failure`'s dict with the reason.
    """
    ray = import_ray()
    outs = [result_path(out)] if len(captures) == 1 else result_paths(captures, out)
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            # "local": always a fresh Ray of our own, never a cluster an earlier `ray start` left behind.
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=False,
                     object_store_memory=LOCAL_OBJECT_STORE_BYTES, logging_level="warning")
        else:
            _check_reachable(address)
            try:
                ray.init(address=address, logging_level="warning")
            except (ConnectionError, RuntimeError) as exc:
                raise ExecutorError(f"--executor ray:{address}: cannot join the Ray cluster there ({exc}); a cluster "
                                    "with token authentication also needs RAY_AUTH_MODE=token and its token") from None
    try:
        return _run(ray, [_Job(str(c), o) for c, o in zip(captures, outs)], threads, progress, keep_work, kwargs)
    finally:
        if started_here:
            ray.shutdown()


def _run(ray: Any, jobs: list[_Job], threads: int, progress: bool, keep_work: bool, kwargs: dict) -> list[dict]:
    task = ray.remote(num_cpus=threads)(_chunk_task)
    models: dict = {}  # the driver loads each model once for all captures
    # Tasks kept in flight: enough to keep every CPU of the cluster busy while the driver opens the
    # next capture, few enough that the driver holds only a handful of captures open at a time.
    window = max(8, 4 * int(ray.cluster_resources().get("CPU", 1)) // threads)
    where: dict[Any, tuple[_Job, int]] = {}
    bar = tqdm(total=0, unit="frame", desc="reconstruct (ray)", disable=not progress, leave=False)
    waiting = list(jobs)

    def open_next() -> None:
        job = waiting.pop(0)
        try:
            job.rec = Reconstruction(job.capture, job.out, model_cache=models, **kwargs)
        except Exception as exc:  # noqa: BLE001 - reported per capture; the others go on
            job.summary = failure(job.capture, job.out, exc)
            return
        rec = job.rec
        todo, job.reused, job.frames = rec.plan()
        job.todo = set(todo)
        job.started = time.perf_counter()
        bar.total += rec.match.num_frames
        bar.update(rec.match.num_frames - job.frames)
        if not job.todo:
            _finish(job, keep_work)
        args = rec.worker_args()
        for i in sorted(job.todo):
            where[task.remote(args, rec.key, i, threads)] = (job, i)

    while waiting or where:
        while waiting and len(where) < window:
            open_next()
        if not where:
            continue
        done, _ = ray.wait(list(where), num_returns=1)
        job, i = where.pop(done[0])
        if job.summary is not None:  # the capture failed already: its other tasks were cancelled
            continue
        try:
            arrays = ray.get(done[0])
            job.rec.write_chunk(i, arrays)
        except Exception as exc:  # noqa: BLE001 - a failed chunk fails its capture only
            job.summary = failure(job.capture, job.out, _cause(exc))
            job.rec = None
            for ref, (other, _) in where.items():
                if other is job:
                    ray.cancel(ref)
            continue
        bar.update(job.rec.chunk_frames(i))
        job.todo.discard(i)
        if not job.todo:
            _finish(job, keep_work)
    bar.close()
    return [j.summary for j in jobs]  # type: ignore[misc] - every job ends with a summary or a failure


def _finish(job: _Job, keep_work: bool) -> None:
    """Track, smooth and write one capture whose chunks are all done."""
    rec = job.rec
    seconds = time.perf_counter() - job.started
    try:
        result, problems = rec.finish(keep_work=keep_work)
    except Exception as exc:  # noqa: BLE001
        job.summary = failure(job.capture, job.out, exc)
        job.rec = None
        return
    job.summary = {"capture": job.capture, **rec.report(result, problems, job.reused, seconds, job.frames).summary()}
    job.rec = None  # the driver keeps only the captures in flight open


__all__ = ["reconstruct_on_ray", "parse_executor", "import_ray", "ExecutorError", "EXECUTORS"]

"""DenseWorker: runs a TSDFMap off the tracking path, fed through a bounded queue.

Open3D's VoxelBlockGrid.integrate/extract hold the Python GIL (measured: a Python thread stalls for the
whole ~30 ms integrate and ~100+ ms extraction), so the default backend is a separate process
("process", spawn start method); "thread" is simpler but stalls other Python threads while it fuses;
"inline" fuses in the caller (tests, debugging). Keyframes are never dropped: ``add_keyframe`` waits
only when ``queue_size`` keyframes are already waiting. Pose updates are applied lazily: the grid is
rebuilt once the queue is empty (several loop closures in a row cost one rebuild). The process worker
lowers its own priority by ``cfg.worker_nice`` (background work on a machine with few cores must not
take CPU from tracking; the bounded queue still guarantees it keeps up) and ``finish(out_dir)`` writes
``dense_stats.json`` (keyframes, integrate ms, the worker's CPU seconds, blocks) next to mesh.ply.
"""

from __future__ import annotations

import json
import os
import queue
import resource
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..background import BackgroundWorker
from ..camera import Camera
from ..procs import children_ignore_sigint, exit_with_parent
from .tsdf import DenseConfig, MeshData, TSDFMap, save_geometry


@dataclass
class DenseResult:
    """What ``DenseWorker.finish`` returns: legacy Open3D mesh and point cloud, stats, written paths."""

    mesh: object
    points: object
    stats: dict = field(default_factory=dict)
    paths: dict = field(default_factory=dict)


def _points_arrays(pcd) -> tuple[np.ndarray, np.ndarray]:
    xyz = np.asarray(pcd.points, dtype=np.float32)
    c = np.asarray(pcd.colors)
    rgb = (np.clip(c, 0, 1) * 255 + 0.5).astype(np.uint8) if len(c) == len(xyz) else np.zeros((len(xyz), 3), np.uint8)
    return xyz, rgb


def _points_o3d(xyz: np.ndarray, rgb: np.ndarray):
    import open3d as o3d

    p = o3d.geometry.PointCloud()
    p.points = o3d.utility.Vector3dVector(xyz.astype(np.float64))
    p.colors = o3d.utility.Vector3dVector(rgb.astype(np.float64) / 255.0)
    return p


class _Server:
    """The worker side: owns the TSDFMap, handles one message at a time."""

    def __init__(self, cfg: DenseConfig, camera: Camera, mode: str = "inline"):
        self.tsdf = TSDFMap(cfg, camera)
        self.cfg = cfg
        self.mode = mode
        self.n_kf = 0
        self.int_ms: list[float] = []
        self.rebuild_ms: list[float] = []
        self.extract_ms = 0.0
        self.cpu_s_at_finish: float | None = None

    def handle(self, msg: tuple, idle: bool) -> tuple | None:
        kind = msg[0]
        if kind == "kf":
            _, kf_id, rgb, depth, T_wc = msg
            t0 = time.perf_counter()
            self.tsdf.integrate(kf_id, rgb, depth, T_wc)
            self.int_ms.append((time.perf_counter() - t0) * 1e3)
            self.n_kf += 1
        elif kind == "poses":
            self.tsdf.update_poses(msg[1], rebuild=False)
        elif kind == "remove":
            self.tsdf.remove(msg[1])
        elif kind == "finish":
            self.cpu_s_at_finish = _cpu_s()
            self.maybe_rebuild()
            t0 = time.perf_counter()
            mesh, pcd = self.tsdf.extract_mesh(), self.tsdf.extract_points()
            self.extract_ms = (time.perf_counter() - t0) * 1e3
            stats = self.stats()
            paths = save_geometry(msg[1], mesh, pcd) if msg[1] is not None else {}
            if msg[1] is not None:
                paths["stats"] = Path(msg[1]) / "dense_stats.json"
                paths["stats"].write_text(json.dumps(stats, indent=2) + "\n")
            return ("result", MeshData.from_o3d(mesh), _points_arrays(pcd), stats, paths)
        else:
            raise ValueError(f"unknown dense worker message {kind!r}")
        if idle:
            self.maybe_rebuild()
        return None

    def maybe_rebuild(self) -> None:
        if self.tsdf.dirty:
            t0 = time.perf_counter()
            self.tsdf.rebuild()
            self.rebuild_ms.append((time.perf_counter() - t0) * 1e3)

    def stats(self) -> dict:
        mem = self.tsdf.memory_bytes()
        return {
            "keyframes": len(self.tsdf.keyframe_ids),
            "integrated": self.n_kf,
            "blocks": self.tsdf.num_blocks,
            "blocks_refused": self.tsdf.blocks_refused,
            "block_bytes": mem["blocks"],
            "keyframe_bytes": mem["keyframes"],
            "integrate_ms_mean": float(np.mean(self.int_ms)) if self.int_ms else 0.0,
            "integrate_ms_max": float(np.max(self.int_ms)) if self.int_ms else 0.0,
            "rebuilds": len(self.rebuild_ms),
            "rebuild_ms_total": float(np.sum(self.rebuild_ms)) if self.rebuild_ms else 0.0,
            "extract_ms": self.extract_ms,
            # CPU seconds of the process the server runs in (the whole worker process in "process" mode,
            # including its start-up imports; the caller's process otherwise)
            "process_cpu_s": _cpu_s(),
            "process_cpu_s_at_finish": self.cpu_s_at_finish,  # ... when finish() arrived (before the last rebuild)
            "worker_mode": self.mode,
            "nice": os.nice(0),
        }


def _last_line(tb: str) -> str:
    """The exception line of a formatted traceback."""
    lines = [x for x in tb.strip().splitlines() if x.strip()]
    return lines[-1].strip() if lines else "no message"


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return float(r.ru_utime + r.ru_stime)


def _serve(inbox, outbox, cfg: DenseConfig, camera: Camera, parent_pid: int | None = None) -> None:
    """Worker loop of the child process of ``parent_pid``: consume messages until 'finish' or 'stop'."""
    import signal

    failed: str | None = None
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run finishes the map after Ctrl-C
    exit_with_parent(parent_pid)  # no orphan after a kill -9 of the run
    if cfg.worker_nice > 0:
        try:
            os.nice(cfg.worker_nice)
        except OSError:
            pass
    try:
        server = _Server(cfg, camera, "process")
    except Exception:
        failed = traceback.format_exc()
        outbox.put(("error", failed))
    while True:
        msg = inbox.get()
        if msg[0] == "stop":
            return
        if failed is not None:
            if msg[0] == "finish":
                outbox.put(("error", failed))
                return
            continue
        try:
            reply = server.handle(msg, idle=inbox.empty())
        except Exception:
            failed = traceback.format_exc()
            outbox.put(("error", failed))
            if msg[0] == "finish":
                return
            continue
        if reply is not None:
            outbox.put(reply)
            if reply[0] == "result":
                return


class DenseWorker:
    """Asynchronous dense mapping: ``add_keyframe`` / ``update_poses`` return at once; ``finish`` drains.

    mode: "process" | "thread" | "inline" (default ``cfg.worker``). Arrays are copied on submit,
    so callers may reuse their buffers.
    """

    def __init__(self, cfg: DenseConfig, camera: Camera, mode: str | None = None):
        cfg.validate()
        self.cfg = cfg
        self.camera = camera
        self.mode = mode or cfg.worker
        self._error: str | None = None
        self._done = False
        if self.mode in ("inline", "thread"):
            self._server = _Server(cfg, camera, self.mode)
        if self.mode == "thread":  # the run's BackgroundWorker; replies (the result) come through the outbox
            self._outbox = queue.Queue()
            self._bg = BackgroundWorker("dense-worker", self._handle_in_thread, maxsize=cfg.queue_size)
        elif self.mode == "process":
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            self._inbox, self._outbox = ctx.Queue(cfg.queue_size), ctx.Queue()
            self._runner = ctx.Process(
                target=_serve, args=(self._inbox, self._outbox, cfg, camera, os.getpid()), daemon=True,
                name="dense-worker"
            )
            with children_ignore_sigint():
                self._runner.start()
        elif self.mode != "inline":
            raise ValueError(f"DenseWorker mode {self.mode!r}: expected 'process', 'thread' or 'inline'")

    def _handle_in_thread(self, msgs: list) -> None:
        for msg in msgs:
            reply = self._server.handle(msg, idle=self._bg.queue_len == 0)
            if reply is not None:
                self._outbox.put(reply)

    # --- producer side ------------------------------------------------------------------------
    def _put(self, msg: tuple) -> None:
        if self._done:
            raise RuntimeError("DenseWorker already finished")
        self._poll()
        if self._error is not None:  # fail at the next message instead of dropping every later keyframe
            self.close()
            raise RuntimeError(f"dense worker failed: {_last_line(self._error)}")
        if self.mode == "inline":
            reply = self._server.handle(msg, idle=True)
            if reply is not None:
                self._take(reply)
            return
        if self.mode == "thread":
            self._bg.put(msg)
            return
        while True:
            try:
                self._inbox.put(msg, timeout=1.0)
                return
            except queue.Full:
                if not self._runner.is_alive():
                    raise self._died() from None

    def add_keyframe(self, kf_id: int, rgb: np.ndarray, depth: np.ndarray, T_wc: np.ndarray) -> None:
        """Queue a keyframe (rgb (H,W,3) uint8, depth (H,W) float32 metres, T_wc 4x4) for fusion."""
        self._put(("kf", int(kf_id), np.array(rgb, dtype=np.uint8), np.array(depth, dtype=np.float32),
                   np.array(T_wc, dtype=np.float64)))

    def update_poses(self, poses: dict[int, np.ndarray]) -> None:
        """Queue corrected keyframe poses {kf_id: T_wc}; the grid is rebuilt when the queue runs empty."""
        self._put(("poses", {int(k): np.array(v, dtype=np.float64) for k, v in poses.items()}))

    def remove_keyframe(self, kf_id: int) -> None:
        self._put(("remove", int(kf_id)))

    # --- consumer side ------------------------------------------------------------------------
    def _take(self, reply: tuple) -> tuple | None:
        if reply[0] == "error":
            self._error = reply[1]
        else:
            return reply
        return None

    def _poll(self) -> None:
        if self.mode == "inline":
            return
        if self.mode == "thread" and self._bg.error is not None and self._error is None:
            e = self._bg.error
            self._error = "".join(traceback.format_exception(type(e), e, e.__traceback__))
        while True:
            try:
                r = self._outbox.get_nowait()
            except queue.Empty:
                return
            self._take(r)

    def finish(self, out_dir: str | Path | None = None, timeout: float | None = None) -> DenseResult:
        """Fuse everything queued, apply pending pose updates, extract; writes mesh.ply/dense_points.ply
        into out_dir when given. Raises RuntimeError if the worker failed."""
        if self._done:
            raise RuntimeError("DenseWorker already finished")
        msg = ("finish", None if out_dir is None else str(out_dir))
        if self.mode == "inline":
            reply = self._server.handle(msg, idle=True)
        elif self.mode == "thread":
            self._put(msg)
            self._bg.join(timeout=1e9 if timeout is None else timeout)
            self._done = True
            try:
                reply = self._outbox.get_nowait()
            except queue.Empty:
                self._poll()
                if self._error is not None:
                    raise RuntimeError(f"dense worker failed: {_last_line(self._error)}") from None
                raise TimeoutError("dense worker did not finish in time") from None
        else:
            self._put(msg)
            t_end = None if timeout is None else time.monotonic() + timeout
            reply = None
            while reply is None:
                try:
                    r = self._outbox.get(timeout=0.5)
                except queue.Empty:
                    if not self._runner.is_alive():
                        try:  # a reply may have been sent just before exiting
                            r = self._outbox.get(timeout=1.0)
                        except queue.Empty:
                            raise self._died() from None
                    elif t_end is not None and time.monotonic() > t_end:
                        raise TimeoutError("dense worker did not finish in time")
                    else:
                        continue
                if r[0] == "error":
                    self._error = r[1]
                    self._done = True
                    self._runner.join(timeout=10)
                    raise RuntimeError(f"dense worker failed: {_last_line(r[1])}")
                reply = self._take(r)
            self._runner.join(timeout=30)
        self._done = True
        _, mesh, (xyz, rgb), stats, paths = reply
        return DenseResult(mesh.to_o3d(), _points_o3d(xyz, rgb), stats, {k: Path(v) for k, v in paths.items()})

    def _died(self) -> RuntimeError:
        """The error for a worker process found dead; what is still queued for it is dropped, so that the
        queue's feeder thread does not block the interpreter's exit on a pipe nobody reads."""
        self._inbox.cancel_join_thread()
        code = self._runner.exitcode
        how = f"exit code {code}" if code is not None and code >= 0 else f"signal {-code}" if code else "no exit code"
        return RuntimeError(f"dense worker died ({how}): {_last_line(self._error) if self._error else 'no message'}")

    def close(self) -> None:
        """Stop the worker without extracting (idempotent)."""
        if self._done or self.mode == "inline":
            self._done = True
            return
        self._done = True
        if self.mode == "thread":
            self._bg.abort(timeout=5)
            return
        try:
            self._inbox.put(("stop",), timeout=1.0)
        except queue.Full:
            pass
        self._runner.join(timeout=5)
        if self._runner.is_alive():
            self._runner.terminate()
            self._runner.join(timeout=5)
        self._inbox.cancel_join_thread()  # the worker is gone: unsent messages must not block the exit

    def __enter__(self) -> "DenseWorker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

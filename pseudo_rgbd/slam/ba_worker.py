"""Local BA in a separate Python process (GTSAM holds the GIL while it optimises; a process does not
block tracking). Protocol on stdin/stdout: 8-byte little-endian length + pickle, request BAProblem
-> reply BAResult (or an exception). Run as ``python -m pseudo_rgbd.slam.ba_worker``.
"""

from __future__ import annotations

import os
import pickle
import struct
import subprocess
import sys
import threading

from ..procs import children_ignore_sigint, exit_with_parent


def _read(f):
    h = f.read(8)
    if len(h) < 8:
        return None
    (n,) = struct.unpack("<Q", h)
    return pickle.loads(f.read(n))


def _write(f, obj) -> None:
    b = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(struct.pack("<Q", len(b)))
    f.write(b)
    f.flush()


class BAWorker:
    """A child process solving BAProblems one at a time. solve() blocks the caller (without the GIL)."""

    def __init__(self):
        env = dict(os.environ)
        env.setdefault("OMP_NUM_THREADS", "1")
        with children_ignore_sigint():  # Ctrl-C is handled by the SLAM process, which closes us
            self._p = subprocess.Popen([sys.executable, "-m", "pseudo_rgbd.slam.ba_worker", str(os.getpid())],
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self._lock = threading.Lock()

    def solve(self, problem):
        with self._lock:
            if self._p.poll() is not None:
                raise RuntimeError("local BA worker process exited")
            _write(self._p.stdin, problem)
            out = _read(self._p.stdout)
        if out is None:
            raise RuntimeError("local BA worker process died")
        if isinstance(out, BaseException):
            raise out
        return out

    def close(self) -> None:
        if self._p.poll() is None:
            try:
                self._p.stdin.close()
                self._p.wait(timeout=10)
            except Exception:
                self._p.kill()


def main() -> None:
    import signal

    from .optimizer import local_bundle_adjustment

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is handled by the SLAM process, which closes us
    exit_with_parent(int(sys.argv[1]) if len(sys.argv) > 1 else None)  # no orphan after a kill -9 of the run

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing else may write to the reply pipe
    while True:
        try:
            req = _read(inp)
        except (EOFError, OSError):
            break
        if req is None:
            break
        try:
            res = local_bundle_adjustment(req)
        except Exception as e:  # send it back to the caller
            res = e
        _write(out, res)


if __name__ == "__main__":
    main()

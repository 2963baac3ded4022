"""Child processes of a run (the local-BA worker, the dense-map worker).

They ignore Ctrl-C: a terminal sends SIGINT to the whole process group, and the run, not its children, decides
what to finish (the dense map is still extracted after Ctrl-C). They exit on their own when the run's process is
gone (``kill -9``), so no worker outlives it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

PARENT_POLL_S = 0.5  # how often a child checks that its parent is alive


@contextlib.contextmanager
def children_ignore_sigint():
    """Start child processes inside this block: they inherit an ignored SIGINT from the start (Python keeps an
    inherited SIG_IGN), before any of their own code runs. A no-op off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def exit_with_parent(parent_pid: int | None = None, poll_s: float = PARENT_POLL_S) -> threading.Thread:
    """In a child process: a daemon thread that ends this process (exit code 1) once ``parent_pid`` (default:
    the current parent) is no longer its parent, i.e. the parent died and the child was re-parented."""
    ppid = os.getppid() if parent_pid is None else int(parent_pid)

    def watch() -> None:
        while True:
            if os.getppid() != ppid:
                os._exit(1)
            time.sleep(poll_s)

    t = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    t.start()
    return t


PARENT_ENV = "PSEUDO_RGBD_PARENT_PID"  # set for a child `pseudo-rgbd run` (run --adapt's SLAM pass): its parent's pid


def exit_with_parent_from_env() -> threading.Thread | None:
    """exit_with_parent for a process started with PARENT_ENV in its environment (a run started by another run);
    None otherwise."""
    pid = os.environ.get(PARENT_ENV)
    return exit_with_parent(int(pid)) if pid and pid.isdigit() else None

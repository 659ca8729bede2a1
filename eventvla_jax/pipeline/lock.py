"""A lock on a run folder: one live process at a time writes into it.

``with hold(run_dir): ...`` creates ``run_dir/.run.lock`` (JSON ``{"pid", "host", "started",
"argv"}``, written to a temporary file and hard-linked into place, so it is never seen half
written) and removes it on exit.  A lock held by a live process -- or by a process on another
host, which cannot be checked from here -- raises :class:`LockError` naming the holder; a lock
left by a dead process of this host (``kill -9``, a crash) is taken over with a message.  The
name ends in ``.lock``, so :mod:`.transfer` leaves it out of exports.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
from typing import Iterator, Optional, TextIO

LOCK_NAME = ".run.lock"


class LockError(RuntimeError):
    """The run folder is held by another live process (or one on another host)."""


def lock_path(run_dir) -> str:
    return os.path.join(os.path.abspath(os.fspath(run_dir)), LOCK_NAME)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host exists (a process of another user counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def read_lock(run_dir) -> Optional[dict]:
    """The record of ``run_dir``'s lock file (None if there is none); LockError if it is unreadable."""
    path = lock_path(run_dir)
    try:
        with open(path) as f:
            rec = json.load(f)
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError) as e:
        raise LockError(f"lock file {path} is unreadable ({e}); delete it if no process uses {run_dir}") from e
    if not isinstance(rec, dict) or not isinstance(rec.get("pid"), int) or not isinstance(rec.get("host"), str):
        raise LockError(f"lock file {path} is not a run lock (needs pid and host); delete it if no process uses "
                        f"{run_dir}")
    return rec


def _describe(rec: dict) -> str:
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(rec.get("started", 0))))
    cmd = " ".join(map(str, rec.get("argv") or []))
    return f"process {rec['pid']} on host {rec['host']} (since {started}{', ' + cmd if cmd else ''})"


def _is_mine(rec: Optional[dict]) -> bool:
    return rec is not None and rec["pid"] == os.getpid() and rec["host"] == socket.gethostname()


def check_free(run_dir) -> None:
    """Raise :class:`LockError` if a live process other than this one holds ``run_dir``; a stale
    lock (dead process of this host) is left for :func:`acquire` to take over."""
    rec = read_lock(run_dir)
    if rec is None or _is_mine(rec):
        return
    path = lock_path(run_dir)
    if rec["host"] != socket.gethostname():
        raise LockError(f"{run_dir} is locked by {_describe(rec)}, which cannot be checked from host "
                        f"{socket.gethostname()}; if that process is gone, delete {path}")
    if pid_alive(rec["pid"]):
        raise LockError(f"{run_dir} is in use by {_describe(rec)}; wait for it to finish or choose another "
                        f"folder (lock file {path})")


def acquire(run_dir, *, out: Optional[TextIO] = sys.stderr) -> str:
    """Lock ``run_dir`` (created if missing) for this process; returns the lock file's path.

    Raises :class:`LockError` if another live process holds it; takes over a stale lock of a dead
    process of this host, saying so on ``out``."""
    os.makedirs(os.path.abspath(os.fspath(run_dir)), exist_ok=True)
    path = lock_path(run_dir)
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump({"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(),
                   "argv": list(sys.argv)}, f)
    try:
        for _ in range(3):
            try:
                os.link(tmp, path)  # atomic: fails if a lock exists
                return path
            except FileExistsError:
                pass
            check_free(run_dir)  # a live holder raises
            rec = read_lock(run_dir)
            if rec is None:
                continue  # released meanwhile
            if _is_mine(rec):
                raise LockError(f"{run_dir} is already locked by this process ({path})")
            if out is not None:
                print(f"[lock] taking over the stale lock {path} of {_describe(rec)}, which is no longer running",
                      file=out, flush=True)
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
        raise LockError(f"could not lock {run_dir}: {path} keeps changing (another process is starting there)")
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def release(path: str) -> None:
    """Remove the lock file ``path`` if this process holds it (another's lock is left alone)."""
    try:
        rec = read_lock(os.path.dirname(path))
    except LockError:
        return
    if _is_mine(rec):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)


@contextlib.contextmanager
def hold(run_dir, *, out: Optional[TextIO] = sys.stderr) -> Iterator[str]:
    """``with hold(run_dir) as path:`` -- :func:`acquire` on entry, :func:`release` on exit."""
    path = acquire(run_dir, out=out)
    try:
        yield path
    finally:
        release(path)

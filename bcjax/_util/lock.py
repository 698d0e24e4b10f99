"""One writer per output, and a writer's clean exit on a termination signal.

``output_lock(path)`` holds an exclusive ``fcntl.flock`` on a lock file beside the output
(``.<name>.lock`` in the output's folder: beside, not inside, so it survives the swap of a checkpoint
folder by bcjax._util.atomic.atomic_dir). The file records the holder (pid, host, command line), so a
second writer is refused at once with one line naming it. The kernel drops a flock when its process
dies, however it dies, so a lock file that a killed run left behind is simply taken over (with a
warning naming the dead holder). The lock is re-entrant within one process: a notebook that calls
``train()`` twice on one folder, one after the other or nested, is never refused by itself.

``exit_on_signal()`` turns SIGTERM and SIGHUP (``docker stop``, a closed terminal, a batch system's
preemption) into a ``Terminated`` exception, as Python already turns SIGINT into KeyboardInterrupt, so
``finally`` blocks and context managers (temporary files, the lock file) clean up before the process
exits. ``deferred_signals()`` holds SIGINT, SIGTERM and SIGHUP back for a short block that must not be
cut in two (the writing of several files that make one result) and acts on them after it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import gc
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from bcjax._util.errors import BcjaxError

logger = logging.getLogger(__name__)

#: The signals that stop a run: Ctrl-C, ``kill``/``docker stop``, a closed terminal.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class OutputLockedError(BcjaxError, OSError):
    """Another process is writing the same output; the message names it (pid, command, host)."""


def lock_path(path: str | os.PathLike) -> Path:
    """The lock file of an output: ``.<name>.lock`` beside it."""
    path = Path(path).absolute()
    return path.with_name(f".{path.name}.lock")


_held: dict[Path, list] = {}  # lock file -> [fd, depth]: this process's locks
_held_guard = threading.Lock()


def _holder(lock: Path) -> dict:
    """What a lock file records of its holder ({} if empty or unreadable)."""
    for _ in range(3):  # the holder writes its record right after taking the lock
        try:
            rec = json.loads(lock.read_text() or "{}")
            return rec if isinstance(rec, dict) else {}
        except (OSError, ValueError):
            time.sleep(0.05)
    return {}


def _describe(rec: dict) -> str:
    if not rec.get("pid"):
        return "another process"
    cmd = " ".join(str(a) for a in rec.get("argv", [])) or "?"
    host = f" on {rec['host']}" if rec.get("host") and rec["host"] != socket.gethostname() else ""
    return f"pid {rec['pid']}{host} ({cmd})"


def _command() -> list[str]:
    """This process's command line (``python -m bcjax.train --out ...``), from /proc where it has one."""
    try:
        args = [a.decode(errors="replace") for a in Path("/proc/self/cmdline").read_bytes().split(b"\0") if a]
    except OSError:
        args = []
    args = args or [sys.executable, *sys.argv]
    return [Path(args[0]).name, *args[1:]]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _acquire(lock: Path, what: str, out: Path) -> int:
    """Open and flock the lock file (non-blocking); the fd, or OutputLockedError naming the holder."""
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise OutputLockedError(
                f"{what} {out} is being written by {_describe(_holder(lock))}: refusing to "
                f"write it too (wait for that run, or choose another path)"
            ) from None
        try:  # the holder before us may have removed the file between our open and our flock
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


@contextlib.contextmanager
def output_lock(path: str | os.PathLike, what: str = "output") -> Iterator[Path]:
    """Hold the exclusive lock of the output ``path`` (a file or a folder) for the block.

    Taken before any check or work on the output: a second writer is refused before it reads or writes
    anything. The output's folder is created if missing (and removed again, if still empty, at the end).
    The lock file is removed when the block ends.

    Args:
        path: The output the block writes.
        what: What is written there, for the message ("checkpoint", "dataset", "eval output").

    Raises:
        OutputLockedError: another process holds the lock; one line naming its pid and command.
    """
    out = Path(path)
    lock = lock_path(out)
    with _held_guard:
        mine = _held.get(lock)
        if mine is not None:  # this process holds it already: re-entrant
            mine[1] += 1
    if mine is not None:
        try:
            yield lock
        finally:
            with _held_guard:
                mine[1] -= 1
        return
    made = []
    d = lock.parent
    while not d.exists():
        made.append(d)
        d = d.parent
    fd = None
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = _acquire(lock, what, out)
    except OutputLockedError:
        _rmdirs(made)
        raise
    except OSError:  # a file in the way, an unwritable folder: the caller's check of the path says why
        _rmdirs(made)
    if fd is None:
        yield lock
        return
    try:
        old = _holder(lock)
        if old.get("pid") and old.get("pid") != os.getpid():
            dead = (
                ""
                if old.get("host") not in (None, socket.gethostname()) or _alive(int(old["pid"]))
                else ", no longer running"
            )
            logger.warning("%s: taking over the lock left by %s%s", out, _describe(old), dead)
        rec = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "argv": _command(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(rec) + "\n").encode(), 0)
        with _held_guard:
            _held[lock] = [fd, 1]
        try:
            yield lock
        finally:
            with _held_guard:
                del _held[lock]
            with contextlib.suppress(FileNotFoundError):
                lock.unlink()  # while still holding it: a waiting writer re-checks the inode (_acquire)
    finally:
        os.close(fd)
        _rmdirs(made)


def _rmdirs(made: list[Path]) -> None:
    """Remove the folders output_lock made, innermost first, where they are still empty."""
    for d in made:
        try:
            d.rmdir()
        except OSError:
            return


# ---------------------------------------------------------------------------
# Signals


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived (``exit_on_signal``); ``signum`` says which. Exit status 128 + signum."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


_got: list[int] = []  # the signals exit_on_signal's handler raised on


def _swallowing(frame) -> bool:
    """Whether an exception raised in ``frame`` would be dropped: a finalizer or a gc callback (jax has one)."""
    if frame is None:
        return False
    code = frame.f_code
    return code.co_name == "__del__" or any(getattr(cb, "__code__", None) is code for cb in gc.callbacks)


def _raise(signum, frame):
    if _swallowing(frame):  # Python would print the exception and go on: deliver the signal again shortly
        threading.Timer(0.05, os.kill, (os.getpid(), signum)).start()
        return
    _got.append(signum)
    raise Terminated(signum)


def _on_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def exit_on_signal() -> Iterator[None]:
    """Raise ``Terminated`` on SIGTERM and SIGHUP in the block (main thread only; elsewhere a no-op)."""
    if not _on_main_thread():
        yield
        return
    old = {s: signal.signal(s, _raise) for s in (signal.SIGTERM, signal.SIGHUP)}
    seen = len(_got)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if len(_got) > seen:  # raised, but dropped somewhere (an ``except BaseException`` that went on): act now
        raise Terminated(_got[seen])


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP back during the block, then act on the first that came.

    After the block, SIGINT raises KeyboardInterrupt and SIGTERM/SIGHUP ``Terminated``. For a short block
    of writes that make one result together (main thread only; elsewhere a no-op).
    """
    if not _on_main_thread():
        yield
        return
    got: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if got:
        if got[0] == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(got[0])

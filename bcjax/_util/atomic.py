"""Atomic file writes: a killed run leaves the old file or the new one, never half a file, never neither.

Files: the bytes go to an unnamed file in the target's directory (Linux
``O_TMPFILE``), which gets a name only for the instant between ``link`` and
``rename`` onto the target; a kill -9 during the write leaves nothing behind.
Where ``O_TMPFILE`` is missing, a hidden named temporary is used (and removed
on any exception).

Directories (checkpoints): the new contents are written into a hidden
temporary directory beside the target, which is then swapped with the old one
in one step (Linux ``renameat2(RENAME_EXCHANGE)``), so the target path always
holds a complete directory; the old contents are removed afterwards. Where the
exchange is not available, the old directory is renamed aside first and
``recover_dir`` puts it back if a kill came between the two renames.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import io
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from bcjax._util.errors import BcjaxError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Atomically write ``data`` to ``path`` (its directory is created if missing)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flag = getattr(os, "O_TMPFILE", None)
    if flag is not None:
        try:
            fd = os.open(path.parent, flag | os.O_WRONLY, 0o666 & ~_umask())
        except OSError:  # a filesystem without O_TMPFILE support
            fd = None
        if fd is not None:
            try:
                with os.fdopen(fd, "wb", closefd=False) as f:
                    f.write(data)
                    f.flush()
                    os.fsync(fd)
                tmp = path.with_name(f".{path.name}.{os.getpid()}.{id(data):x}")
                try:
                    os.link(f"/proc/self/fd/{fd}", tmp, follow_symlinks=True)
                except OSError:  # e.g. overlay filesystems refuse to link an O_TMPFILE: the named fallback below
                    tmp = None
                if tmp is not None:
                    try:
                        os.replace(tmp, path)
                    finally:
                        if tmp.exists():
                            tmp.unlink()
                    return path
            finally:
                os.close(fd)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a hidden temporary path beside ``path``; move it into place on success.

    For writers that need a file name (e.g. savefig); the temporary file is
    removed if the block raises. Prefer ``write_bytes`` where the bytes are at hand.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path, text: str) -> Path:
    """Atomically write ``text`` (UTF-8) to ``path``."""
    return write_bytes(path, text.encode())


def write_json(path, obj: Any) -> Path:
    """Atomically write ``obj`` as indented JSON."""
    return write_text(path, json.dumps(obj, indent=2) + "\n")


def npz_bytes(**arrays: np.ndarray) -> bytes:
    """The bytes of an .npz file holding ``arrays``."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def write_npz(path, **arrays: np.ndarray) -> Path:
    """Atomically write arrays to an .npz file."""
    return write_bytes(path, npz_bytes(**arrays))


def write_with(path, writer: Callable[[Path], None]) -> None:
    """Atomically write ``path`` with ``writer(tmp_path)`` (e.g. savefig)."""
    with atomic_path(path) as tmp:
        writer(tmp)


# ---------------------------------------------------------------------------
# Directories

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: the filesystem cannot exchange
        return False
    raise OSError(err, f"exchanging {a} and {b}: {os.strerror(err)}")


def _aside(path: Path) -> Path:
    return path.with_name(f".{path.name}.old")


def recover_dir(path: str | os.PathLike) -> None:
    """Put back a directory left aside by a kill in the middle of ``atomic_dir`` (no-exchange fallback)."""
    path = Path(path)
    old = _aside(path)
    if not path.exists() and old.is_dir():
        os.replace(old, path)


def _stale_temps(path: Path) -> list[Path]:
    return [p for p in path.parent.glob(f".{path.name}.tmp*") if p.is_dir()]


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a hidden temporary directory beside ``path``; swap it into place on success.

    The old contents of ``path`` (if any) are replaced in one step and then
    removed; if the block raises, ``path`` is untouched and the temporary is
    removed. Temporaries that an earlier killed run left are removed first.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    recover_dir(path)
    for stale in _stale_temps(path):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp", dir=path.parent))
    try:
        yield tmp
        for f in tmp.iterdir():  # the contents on disk before they become visible
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        if path.exists() and _exchange(tmp, path):
            shutil.rmtree(tmp)  # now holds the old contents
            return
        old = None
        if path.exists():
            old = _aside(path)
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


class OutputError(BcjaxError, ValueError):
    """An output path that cannot or must not be written."""


def check_output(
    path: str | os.PathLike, what: str, *, directory: bool, ours: Callable[[Path], bool] | None = None
) -> Path:
    """Refuse an output path before any work: one line naming the path and why.

    Args:
        path: Where the run will write.
        what: What is written there, for the message ("checkpoint", "dataset", "eval output").
        directory: Whether the output is a directory (else a file).
        ours: For a path that already exists: True if it holds an output of the
            same kind, which may then be replaced. None: an existing path of the
            right type (file or directory) may be replaced.

    Raises:
        OutputError: if the path is of the wrong type, holds something that is
            not ours, or its first existing ancestor is not a writable directory.
    """
    path = Path(path)
    if path.exists() or path.is_symlink():
        if directory and not path.is_dir():
            raise OutputError(f"{what} path {path} is an existing file, not a directory: refusing to replace it")
        if not directory and path.is_dir():
            raise OutputError(f"{what} path {path} is an existing directory: refusing to replace it with a file")
        if ours is not None and not ours(path) and not (directory and not any(path.iterdir())):
            raise OutputError(
                f"{what} path {path} exists and does not hold a bcjax {what}: refusing to replace it "
                "(choose another path or remove it yourself)"
            )
        parent = path.parent
    else:
        parent = path.parent
    anc = parent
    while not anc.exists():
        if anc.is_symlink():
            raise OutputError(f"{what} path {path}: {anc} is a broken link")
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{what} path {path}: {anc} is a file, not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputError(f"{what} path {path}: {anc} is not writable")
    return path

"""Durable file writes: a temporary file beside the target, fsynced, given the umask's mode, renamed into place."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "content_checksum", "file_mode", "fsync_dir", "sha256_file"]


def file_mode() -> int:
    """The mode a new file gets under the process umask: ``0o666 & ~umask``."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def fsync_dir(folder) -> None:
    """Flush a folder's entries (a rename in it) to disk, where the platform allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path, write_fn: Callable[[Path], object]) -> Path:
    """Write ``path`` through ``write_fn(tmp)`` so that readers see the old file or the whole new one.

    ``write_fn`` writes a temporary file in the same folder; it is fsynced,
    given :func:`file_mode`, renamed over ``path`` and the folder fsynced. On
    any error (or an interrupt) the temporary file is removed and ``path`` is
    left as it was.

    Raises
    ------
    OSError
        When the folder cannot be created or written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        write_fn(tmp)
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def sha256_file(path) -> str:
    """The SHA-256 hex digest of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def content_checksum(ds, skip: str = "checksum") -> str:
    """SHA-256 of an xarray dataset's content: every variable's name, dims, dtype, shape and bytes, and every attribute but ``skip`` (the one that stores the checksum).

    It changes when any stored number, name or setting changes, so a file
    edited after it was written is caught when it is read back. Object
    (string) arrays are hashed through their JSON list.
    """
    digest = hashlib.sha256()
    for name in sorted(ds.variables):
        value = np.ascontiguousarray(ds[name].values)
        text = value.dtype.kind in "OUS"  # netCDF may read fixed-width strings back as objects
        digest.update(f"{name}|{'str' if text else value.dtype.str}|{value.shape}|{ds[name].dims}|".encode())
        digest.update(json.dumps(value.tolist()).encode() if text else value.tobytes())
    for name in sorted(k for k in ds.attrs if k != skip):
        value = ds.attrs[name]
        value = value if isinstance(value, str) else np.asarray(value).tolist()
        digest.update(f"{name}={json.dumps(value)}|".encode())
    return digest.hexdigest()

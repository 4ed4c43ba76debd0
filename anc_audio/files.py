"""What anc-audio writes to disk, and the checks before it does.

Every result file is written whole or not at all (:func:`write_text_atomic`); a
destination is checked before minutes of measurement are spent on it
(:func:`check_destination`: writable, enough free space); and every message is
one line naming the path.
"""

import contextlib
import os
import secrets
import shutil
from pathlib import Path

import numpy as np

from .errors import AncError

MB = 1 << 20


def plain(v):
    """Plain data for JSON and YAML: tuples to lists, numpy arrays and scalars to Python's."""
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    return v


def rounded(v, decimals=9):
    """Plain data (:func:`plain`) with every float rounded to `decimals` (and -0.0 as 0.0): what a hash or a
    comparison of positions and angles should see, since those made through a libm's trigonometry differ in their
    last bits from one CPU to another."""
    v = plain(v)
    if isinstance(v, dict):
        return {k: rounded(x, decimals) for k, x in v.items()}
    if isinstance(v, list):
        return [rounded(x, decimals) for x in v]
    if isinstance(v, float):
        return round(v, decimals) + 0.0
    return v


def finite_or_null(v):
    """Plain data (:func:`plain`) with every NaN and infinity as None: JSON's null, which strict readers take
    (they refuse NaN and Infinity)."""
    if isinstance(v, dict):
        return {k: finite_or_null(x) for k, x in v.items()}
    if isinstance(v, list):
        return [finite_or_null(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def short(v):
    """`v` as text for a one-line message: at most 60 characters."""
    s = str(v)
    return s if len(s) <= 60 else s[:57] + "..."


def describe(exc):
    """An OSError in a few words: 'No space left on device', 'Read-only file system' ..."""
    return exc.strerror or str(exc) if isinstance(exc, OSError) else str(exc)


def existing_ancestor(path):
    """The nearest folder at or above `path` that exists (where a new folder would be made)."""
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_destination(path, need_bytes=0, what="folder", error=AncError, file=False):
    """Refuse, before any work, a destination that cannot take what will be written there.

    Parameters
    ----------
    path : path
        A folder that will be made (with its parents) or replaced, or a file that will be written.
    need_bytes : int
        Estimated size of what will be written; refused when the file system has less free.
    what : str
        Names the destination in messages ('calibration folder', '--json file' ...).
    error : type
        The AncError subclass to raise.
    file : bool
        `path` is a file, written into a folder that must exist; else a folder, made with its parents.
    """
    path = Path(path)
    if file:
        base = path.parent if str(path.parent) else Path(".")
        if path.is_dir():
            raise error(f"{path}: a folder, not a {what}")
        if not base.is_dir():
            raise error(f"{base}: no such folder for the {what} {path}")
    else:
        base = existing_ancestor(path)
        if not base.is_dir():
            raise error(f"{base}: a file, not a folder: the {what} {path} cannot be made there")
    probe = base / f".anc-audio-probe-{os.getpid()}-{secrets.token_hex(3)}"
    try:
        probe.write_bytes(b"")
    except OSError as exc:
        raise error(f"{base}: cannot write the {what} there: {describe(exc)}") from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    if need_bytes:
        free = shutil.disk_usage(base).free
        if free < need_bytes:
            raise error(f"{base}: {free / MB:.0f} MB free, the {what} {path} needs about {need_bytes / MB:.0f} MB: "
                        "free some space or choose another place")


@contextlib.contextmanager
def replacing(path):
    """A temporary name beside `path` (same suffix: writers that go by it still do) to write to; it replaces
    `path` when the block ends, and is removed when the block fails: `path` is written whole or not at all."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}-{secrets.token_hex(3)}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def write_text_atomic(path, text):
    """Write `text` to `path` whole or not at all (a temporary file beside it is renamed over it)."""
    with replacing(path) as tmp:
        tmp.write_text(text)


def pid_alive(pid):
    """True when a process `pid` runs on this machine (a write it started may still be going on)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return pid > 0


"""Where the bundled rigs and their shipped scenes are, and where computed scenes go.

Installed (a wheel, ``pip install .``), the repository's ``rigs/`` is the package data
``anc_audio/rigs/`` (pyproject.toml maps it); in a checkout or an editable install it is ``rigs/`` beside
the package. Either may be read-only (a system-wide install), so a scene computed for a rig whose folder
cannot be written goes to the user's cache instead (``$XDG_CACHE_HOME/anc-audio``, else
``~/.cache/anc-audio``); the shipped scenes are read wherever the rig is.
"""

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def rigs_dir():
    """The folder of the bundled rig files."""
    installed = _PACKAGE / "rigs"
    return installed if installed.is_dir() else _PACKAGE.parent / "rigs"


def shipped_cache():
    """The folder of the shipped scenes (transfer matrices that take minutes of BEM to compute)."""
    return rigs_dir() / "cache"


def user_cache():
    """The user's cache folder for computed scenes."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "anc-audio"


def writable(folder):
    """True when `folder` can be written, or made in the nearest existing folder above it."""
    from .files import existing_ancestor

    p = Path(folder)
    return os.access(p if p.is_dir() else existing_ancestor(p), os.W_OK)

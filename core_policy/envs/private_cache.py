"""Directories only this user can write: where derived data that is trusted on reuse may live.

Why: a cache that is read back without re-deriving it (a decompressed replay map, a recorded
content digest) is only as trustworthy as the directory it sits in. A fixed path under the
system temporary directory is world-writable: another user can plant a file under the name a
run will look for, or a symlink that makes the run write elsewhere. So such caches live either
in a directory this user owns and no one else can write (a work directory's ``data/``, made by
this user), or in a per-user cache created mode 0700: ``$CORE_POLICY_CACHE_DIR``, else
``$XDG_CACHE_HOME/core_policy``, else ``~/.cache/core_policy``.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path


class UnsafeCacheError(PermissionError):
    """A cache directory that another user could write (or owns); nothing is trusted in it."""


def is_private(path: Path) -> bool:
    """True for an existing directory (not a symlink) that this user owns and that neither its
    group nor others may write: what a run writes there, only this user could have replaced."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    return (
        stat.S_ISDIR(st.st_mode)
        and st.st_uid == os.getuid()
        and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
    )


def private_subdir(parent: Path, name: str) -> Path:
    """``parent/name``, created mode 0700 if absent; UnsafeCacheError when it exists but is not
    private (another user's directory, a symlink, or group/world-writable)."""
    path = parent / name
    with contextlib.suppress(FileExistsError):
        path.mkdir(mode=0o700, parents=False)
    if not is_private(path):
        raise UnsafeCacheError(
            f"cache directory {path} is not private to this user (owner, symlink or write "
            f"permission for others); remove it or set $CORE_POLICY_CACHE_DIR"
        )
    return path


def user_cache_dir(*parts: str) -> Path:
    """The per-user cache (module docstring) or a subdirectory of it, each level mode 0700."""
    base = os.environ.get("CORE_POLICY_CACHE_DIR")
    if base:
        root = Path(base).expanduser()
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not is_private(root):
            raise UnsafeCacheError(f"$CORE_POLICY_CACHE_DIR={root} is not private to this user")
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        home = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
        home.mkdir(parents=True, exist_ok=True)
        root = private_subdir(home, "core_policy")
    for part in parts:
        root = private_subdir(root, part)
    return root

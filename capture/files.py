"""Private store files: every folder the store holds is 0750, every file 0640, optionally of one group; a file
holding secrets (a rig config with the API's hashes) 0600.

Why: the store holds photographs of people (some of which the API shows only to the technician console) and
the pipeline queue; with the usual umask they would be readable by every local user. The modes are set
explicitly, never taken from the umask: a folder is chmodded right after ``mkdir``, a file is created with
its mode and ``fchmod``-ed before its first byte, so an atomic write (temporary file, rename) ends with the
right mode. ``group`` (``store.group`` in the rig config) names the group of a separate processing user:
every folder and file is then given that group, whose bits (r-x, r--) let that user read the store.

A secret file is the owner's alone (0600): not even the processing group reads it. Which files are secret is
the caller's to say (``secret=`` of :meth:`Privacy.open_new`, :meth:`Privacy.fix` and :meth:`Privacy.repair`);
the store's are the rig configs at its top (:meth:`capture.store.ShootStore.is_secret`).

Writers outside capture (recon's shoot writer, the pipeline's outputs) create their files with the umask's
mode; :meth:`Privacy.repair` fixes a whole folder after them, and the daemon repairs the whole store at start.
Symbolic links are never followed or changed.
"""

from __future__ import annotations

import grp
import logging
import os
import stat
from collections.abc import Callable
from pathlib import Path

__all__ = ["DIR_MODE", "FILE_MODE", "PRIVATE", "SECRET_MODE", "Privacy", "group_id"]

log = logging.getLogger(__name__)

DIR_MODE = 0o750
FILE_MODE = 0o640
SECRET_MODE = 0o600


def group_id(name: str) -> int:
    """The id of group ``name``; ``ValueError`` naming it when this machine has no such group."""
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        raise ValueError(f"no group {name!r} on this machine") from None


class Privacy:
    """The modes (and optional group) of the store's folders and files; see the module docstring."""

    def __init__(self, group: str | None = None) -> None:
        self.group = group
        self.gid = None if group is None else group_id(group)

    def __repr__(self) -> str:
        return f"Privacy(group={self.group!r})"

    def fix(self, path: Path, *, secret: bool = False) -> bool:
        """Give ``path`` (a folder or a file; never a link) its mode (a ``secret`` file 0600) and group; True if
        anything changed."""
        st = os.lstat(path)
        if stat.S_ISLNK(st.st_mode):
            return False
        want = DIR_MODE if stat.S_ISDIR(st.st_mode) else SECRET_MODE if secret else FILE_MODE
        changed = False
        if self.gid is not None and st.st_gid != self.gid:
            os.chown(path, -1, self.gid, follow_symlinks=False)
            changed = True
        if stat.S_IMODE(st.st_mode) != want:
            os.chmod(path, want)
            changed = True
        return changed

    def fix_fd(self, fd: int, *, secret: bool = False) -> None:
        """Give an open new file its mode and group before anything is written to it."""
        os.fchmod(fd, SECRET_MODE if secret else FILE_MODE)
        if self.gid is not None:
            os.fchown(fd, -1, self.gid)

    def mkdir(self, path: Path, *, parents: bool = False, exist_ok: bool = False) -> None:
        """``path.mkdir`` where every folder it creates (ancestors too, with ``parents``) gets the private mode."""
        missing: list[Path] = []
        p = path
        while not p.exists() and (parents or p == path) and p != p.parent:
            missing.append(p)
            p = p.parent
        if not missing:
            path.mkdir(parents=parents, exist_ok=exist_ok)  # exists (raises unless exist_ok) or a missing parent
            return
        for d in reversed(missing):
            try:
                d.mkdir()
            except FileExistsError:  # made meanwhile by another thread or process
                if d == path and not exist_ok:
                    raise
                if not d.is_dir():
                    raise
                continue
            self.fix(d)

    def open_new(self, path: Path, *, secret: bool = False) -> int:
        """A new (or truncated) file ``path`` opened for writing, already of the private (or secret) mode and group."""
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, SECRET_MODE if secret else FILE_MODE)
        try:
            self.fix_fd(fd, secret=secret)
        except BaseException:
            os.close(fd)
            raise
        return fd

    def repair(self, root: Path, *, secret: Callable[[Path], bool] | None = None) -> int:
        """Fix ``root`` and everything under it (links are left alone; the files ``secret`` says hold secrets
        0600); returns how many paths were changed.

        Paths that vanish during the walk (a writer's temporary file renamed away) are skipped; paths this
        process may not change (another user's files) are skipped and logged once, with how many there were —
        one foreign file must not stop the daemon from starting.
        """
        if not root.is_dir() or root.is_symlink():
            return 0
        n = 0
        refused: list[tuple[Path, OSError]] = []
        paths = (Path(top) / name for top, dirs, files in os.walk(root) for name in (*dirs, *files))
        for p in (*paths, root):
            try:
                n += self.fix(p, secret=secret is not None and secret(p))
            except FileNotFoundError:
                continue
            except PermissionError as exc:
                refused.append((p, exc))
        if refused:
            first, why = refused[0]
            log.warning("%s: cannot make %d path(s) private (first: %s: %s)", root, len(refused), first,
                        why.strerror or why)
        return n


#: the default: private modes, the process's own group
PRIVATE = Privacy()

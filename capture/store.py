"""The shoot store: where shots are written, committed, and found again after a crash.

Layout under ``config.store_dir``::

    staging/<shot id>/journal.json      a shot in progress: its journal (rewritten atomically at each step)
    staging/<shot id>/shoot/            the shoot folder being written (recon.shoot layout)
    shoots/<shot id>/                   committed shoots: each passes recon.shoot.load_shoot
    failed/<shot id>/journal.json       shots that stored nothing usable (or were aborted), kept with
    failed/<shot id>/shoot/             whatever frames they got (a "failed" manifest says why)
    pipeline.sqlite                     the pipeline queue (capture.queue)
    paired-booths.json                  the paired booth kiosks (ui.web.pairing; 0600, like a rig config here)

Why it is crash-safe: a file in the shoot folder is written to a temporary name, fsynced and renamed
(recon.shoot's writer does that); the manifest is written last; the folder becomes a shoot only by one
``rename(staging/<id>/shoot, shoots/<id>)`` (atomic on one file system; parent folders fsynced). So after
``kill -9`` at any point, ``shoots/`` holds only whole shoots, and ``staging/`` holds a journal that says
how far the shot got — :meth:`ShootStore.staged` returns them for the daemon to resume or fail. The
journal is JSON: ``shoot_id``, ``state``, ``history``, ``trigger`` (epoch seconds of the fire, the fire
report), and per camera (by serial) its ``status`` (``pending`` → ``stored`` | ``rejected`` | ``failed``),
frame reference, size, SHA-256 and error.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import re
import secrets
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from capture.errors import CaptureError
from capture.files import PRIVATE, Privacy, group_id
from recon.shoot import MANIFEST_NAME, NestedTooDeep, parse_bounded, read_manifest

__all__ = ["PAIRINGS_FILE", "SHOT_ID", "ShootStore", "ShotNotFound", "Staging", "StoreError", "checked_manifest",
           "manifest_missing", "manifest_status", "store_problems"]

log = logging.getLogger(__name__)

#: What a shot id looks like (it names folders and appears in URLs).
SHOT_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,95}$")
JOURNAL = "journal.json"
#: the booth pairings at the top of the store (``ui.web.pairing``): a secret file like the rig configs
PAIRINGS_FILE = "paired-booths.json"


class StoreError(CaptureError, OSError):
    """The store cannot do what was asked (a folder it needs is missing or taken)."""


class ShotNotFound(CaptureError, LookupError):
    """No stored, failed or staged shot has that id."""


def fsync_dir(path: Path) -> None:
    """Make a rename or a new entry in ``path`` durable (directory fsync; a no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes, *, durable: bool = True, privacy: Privacy = PRIVATE,
                       secret: bool = False) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (readers see the old or the new file,
    never a part); ``durable`` also fsyncs the file first, so it survives a power cut, not just a crash. The
    file is private from its creation (:mod:`capture.files`: 0640, or 0600 when ``secret``; ``privacy``'s group)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(privacy.open_new(tmp, secret=secret), "wb") as fh:
        fh.write(data)
        if durable:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: Path, data: Any, *, durable: bool = True, privacy: Privacy = PRIVATE) -> None:
    atomic_write_bytes(path, (json.dumps(data, separators=(",", ":"), default=str) + "\n").encode("utf-8"),
                       durable=durable, privacy=privacy)


def store_problems(root: str | Path, group: str | None = None) -> list[str]:
    """Why a store at ``root`` (of ``group``, ``store.group``) could not be used, one line each (none: it can).

    Tried for real rather than guessed from permission bits (root may write anywhere by the bits, and still not
    under ``/proc``): a throwaway folder with a file in it is made, given the group, and removed again, in the
    store when it exists, else in the nearest folder above it that does (where the store would be created).
    Nothing else is left behind; what the daemon starts on is no more than this.
    """
    root = Path(root)
    problems: list[str] = []
    probe = root
    while not os.path.lexists(probe) and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        what = "the store" if probe == root else f"{probe}, where it would be created,"
        return [f"store.path: {root}: {what} is not a folder"]
    if probe == root:
        problems += [f"store.path: {root / sub} is not a folder" for sub in ("staging", "shoots", "failed")
                     if os.path.lexists(root / sub) and not (root / sub).is_dir()]
    try:
        trial = Path(tempfile.mkdtemp(prefix=".hairbooth-check-", dir=probe))
    except OSError as exc:
        where = "" if probe == root else f" (in {probe})"
        return [*problems, f"store.path: {root} cannot be created or written{where}: {exc.strerror or exc}"]
    try:
        fd = os.open(trial / "probe", os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o600)
        try:
            os.write(fd, b"x")
        finally:
            os.close(fd)
        if group is not None:
            try:
                os.chown(trial, -1, group_id(group))
            except (OSError, ValueError) as exc:
                why = exc.strerror if isinstance(exc, OSError) else str(exc)
                problems.append(f"store.group: the store cannot be given to group {group!r} ({why}): the daemon's user "
                                "must be a member of it")
    except OSError as exc:
        problems.append(f"store.path: {root} cannot be written: {exc.strerror or exc}")
    finally:
        shutil.rmtree(trial, ignore_errors=True)
    return problems


def check_shot_id(shot_id: str) -> str:
    if not isinstance(shot_id, str) or not SHOT_ID.match(shot_id):
        raise ShotNotFound(f"{shot_id!r} is not a shot id")
    return shot_id


class Staging:
    """A shot in progress: ``root`` = ``staging/<id>``, ``shoot_dir`` the folder being written, ``journal`` its state.

    :meth:`save` rewrites the journal atomically (temp file, fsync, rename); the shot calls it after each step.
    """

    def __init__(self, root: Path, journal: dict[str, Any], privacy: Privacy = PRIVATE) -> None:
        self.root = root
        self.journal = journal
        self.privacy = privacy

    @property
    def shot_id(self) -> str:
        return str(self.journal["shoot_id"])

    @property
    def shoot_dir(self) -> Path:
        return self.root / "shoot"

    @property
    def rejected_dir(self) -> Path:
        return self.shoot_dir / "rejected"

    def save(self, *, durable: bool = True) -> None:
        """Rewrite the journal atomically; ``durable=False`` skips the fsync (per-frame progress: a frame the
        journal lost after a power cut is still on disk and on its card, and is checked or fetched again)."""
        self.journal["saved_at"] = time.time()
        atomic_write_json(self.root / JOURNAL, self.journal, durable=durable, privacy=self.privacy)

    def camera(self, serial: str) -> dict[str, Any]:
        cam: dict[str, Any] = self.journal["cameras"][serial]
        return cam

    def write_rejected(self, name: str, data: bytes) -> str:
        """Keep a frame that failed verification under ``rejected/`` (never lost; not a shoot image)."""
        self.privacy.mkdir(self.rejected_dir, parents=True, exist_ok=True)
        atomic_write_bytes(self.rejected_dir / name, data, privacy=self.privacy)
        return f"rejected/{name}"

    def remove_temp_files(self) -> int:
        """Delete temporary files a killed writer left behind (``.<name>.tmp<pid>``); returns how many."""
        n = 0
        if self.root.is_dir():
            for p in self.root.rglob(".*.tmp*"):
                if p.is_file():
                    p.unlink()
                    n += 1
        return n


class ShootStore:
    """The store under ``root`` (see the module docstring).

    Private (:mod:`capture.files`): every folder it creates is 0750, every file 0640, of group ``group`` when
    given (``store.group``: a separate processing user's group); :meth:`repair_modes` fixes a whole store.
    """

    def __init__(self, root: str | Path, *, group: str | None = None) -> None:
        self.root = Path(root)
        try:
            self.privacy = Privacy(group)
        except ValueError as exc:
            raise StoreError(f"store {self.root}: {exc}") from None
        for sub in ("staging", "shoots", "failed"):
            self.privacy.mkdir(self.root / sub, parents=True, exist_ok=True)
        if group is not None:
            try:
                self.privacy.fix(self.root)
            except OSError as exc:
                raise StoreError(f"store {self.root}: cannot give it to group {group!r}: "
                                 f"{exc.strerror or exc}") from None

    def is_secret(self, path: Path) -> bool:
        """Whether ``path`` is one of the store's secret files (0600): a rig config (``*.toml``) at its top, which
        holds the API's hashes (``hairbooth daemon --mock`` writes its ``mock-rig.toml`` there), and the booth
        pairings (:data:`PAIRINGS_FILE`)."""
        return path.parent == self.root and (path.suffix == ".toml" or path.name == PAIRINGS_FILE)

    def repair_modes(self) -> int:
        """Give every folder and file of the store its private mode and group (secret files 0600); returns (and
        logs) how many paths were changed."""
        n = self.privacy.repair(self.root, secret=self.is_secret)
        if n:
            log.warning("store %s: repaired the mode or group of %d path(s) (folders 0750, files 0640, configs 0600%s)",
                        self.root, n, f", group {self.privacy.group}" if self.privacy.group else "")
        else:
            log.info("store %s: every folder and file is private", self.root)
        return n

    @property
    def queue_path(self) -> Path:
        return self.queue_path_of(self.root)

    @staticmethod
    def queue_path_of(root: str | Path) -> Path:
        """The pipeline queue's database in the store at ``root``."""
        return Path(root) / "pipeline.sqlite"

    @property
    def shoots_dir(self) -> Path:
        return self.root / "shoots"

    @property
    def failed_dir(self) -> Path:
        return self.root / "failed"

    @property
    def staging_dir(self) -> Path:
        return self.root / "staging"

    # ------------------------------------------------------------------ ids
    def new_id(self, clock: Callable[[], float] = time.time) -> str:
        """``YYYYMMDD-HHMMSS-xxxx`` (UTC; random suffix), unused in every part of the store."""
        while True:
            stamp = _dt.datetime.fromtimestamp(clock(), _dt.UTC).strftime("%Y%m%d-%H%M%S")
            sid = f"{stamp}-{secrets.token_hex(2)}"
            if not any((self.root / sub / sid).exists() for sub in ("staging", "shoots", "failed")):
                return sid

    # ------------------------------------------------------------------ writing
    def begin(self, shot_id: str, journal: dict[str, Any]) -> Staging:
        """Create ``staging/<id>`` with its first journal; the shoot folder is created by the writer."""
        check_shot_id(shot_id)
        root = self.staging_dir / shot_id
        if root.exists() or (self.shoots_dir / shot_id).exists() or (self.failed_dir / shot_id).exists():
            raise StoreError(f"shot {shot_id} already exists in {self.root}")
        self.privacy.mkdir(root)
        st = Staging(root, {**journal, "shoot_id": shot_id}, self.privacy)
        st.save()
        fsync_dir(self.staging_dir)
        return st

    def commit(self, staging: Staging) -> Path:
        """Present the staged shoot: one rename into ``shoots/``, then drop the staging folder."""
        dest = self.shoots_dir / staging.shot_id
        src = staging.shoot_dir
        if not (src / MANIFEST_NAME).is_file():
            raise StoreError(f"shot {staging.shot_id}: refusing to commit a shoot without {MANIFEST_NAME}")
        if dest.exists():
            raise StoreError(f"shot {staging.shot_id}: {dest} already exists")
        for d in (src / "images", src / "calibration", src / "rejected", src):
            if d.is_dir():
                fsync_dir(d)
        os.rename(src, dest)
        fsync_dir(self.shoots_dir)
        fsync_dir(staging.root)
        self._drop_staging(staging)
        return dest

    def fail(self, staging: Staging) -> Path:
        """Move a shot that stored nothing usable (journal and any frames) to ``failed/<id>``."""
        dest = self.failed_dir / staging.shot_id
        if dest.exists():
            raise StoreError(f"shot {staging.shot_id}: {dest} already exists")
        staging.remove_temp_files()
        os.rename(staging.root, dest)
        fsync_dir(self.failed_dir)
        fsync_dir(self.staging_dir)
        staging.root = dest
        return dest

    def _drop_staging(self, staging: Staging) -> None:
        shutil.rmtree(staging.root, ignore_errors=True)
        fsync_dir(self.staging_dir)

    def finish_committed(self, staging: Staging) -> None:
        """After a crash between the commit rename and the staging clean-up: drop the leftover staging folder."""
        self._drop_staging(staging)

    # ------------------------------------------------------------------ reading
    def staged(self) -> list[Staging]:
        """Shots left in ``staging/`` (after a crash), oldest first; unreadable journals get a stub journal."""
        out = []
        for root in sorted(p for p in self.staging_dir.iterdir() if p.is_dir()):
            try:
                journal = _read_journal(root / JOURNAL)
                if not isinstance(journal, dict) or journal.get("shoot_id") != root.name:
                    raise ValueError("journal does not name this shot")
            except (OSError, ValueError) as exc:
                log.warning("staged shot %s has no readable journal (%s)", root.name, exc)
                journal = {"shoot_id": root.name, "state": None, "history": [], "cameras": {}, "journal_error": str(exc)}
            out.append(Staging(root, journal, self.privacy))
        return out

    def locate(self, shot_id: str) -> tuple[str, Path]:
        """``("stored" | "failed" | "staging", shoot folder)`` of a shot; :class:`ShotNotFound` otherwise."""
        check_shot_id(shot_id)
        if (self.shoots_dir / shot_id).is_dir():
            return "stored", self.shoots_dir / shot_id
        if (self.failed_dir / shot_id).is_dir():
            return "failed", self.failed_dir / shot_id / "shoot"
        if (self.staging_dir / shot_id).is_dir():
            return "staging", self.staging_dir / shot_id / "shoot"
        raise ShotNotFound(f"no shot {shot_id} in this store")  # the answer of an open route: no server path

    def journal(self, shot_id: str) -> dict[str, Any] | None:
        """The journal of a failed or staged shot (committed shoots keep theirs in the manifest)."""
        where, _ = self.locate(shot_id)
        base = {"failed": self.failed_dir, "staging": self.staging_dir}.get(where)
        if base is None:
            return None
        try:
            journal = _read_journal(base / shot_id / JOURNAL)
        except (OSError, ValueError):
            return None
        return journal if isinstance(journal, dict) else None

    def manifest(self, shot_id: str) -> dict[str, Any] | None:
        """The raw ``manifest.json`` of a shot (None while it is not written, or when it is damaged:
        :func:`checked_manifest`)."""
        _, d = self.locate(shot_id)
        return checked_manifest(d)[0]

    def safe_file(self, shot_id: str, relpath: str) -> Path:
        """The file ``relpath`` inside shot ``shot_id``'s folder — never anything outside it.

        Refused (:class:`ShotNotFound`): absolute paths, ``..`` or empty components, backslashes and NUL
        bytes, and any path whose real location (symlinks resolved) is not inside the shoot's real folder.
        """
        _, root = self.locate(shot_id)
        bad = (not relpath or "\x00" in relpath or "\\" in relpath or relpath.startswith("/")
               or any(part in ("", ".", "..") for part in relpath.split("/")))
        if bad:
            raise ShotNotFound(f"shot {shot_id}: {relpath!r} is not a file path inside the shoot")
        real_root = root.resolve()
        target = (root / relpath).resolve()
        if not target.is_relative_to(real_root) or target == real_root:
            raise ShotNotFound(f"shot {shot_id}: {relpath!r} leads outside the shoot")
        if not target.is_file():
            raise ShotNotFound(f"shot {shot_id}: no file {relpath}")
        return target

    def iter_shots(self) -> Iterator[tuple[str, str, Path]]:
        """``(shot id, where, shoot folder)`` of every shot, newest id first."""
        rows = []
        for where, base, inner in (("stored", self.shoots_dir, ""), ("failed", self.failed_dir, "shoot"),
                                   ("staging", self.staging_dir, "shoot")):
            for p in base.iterdir():
                if p.is_dir() and SHOT_ID.match(p.name):
                    rows.append((p.name, where, p / inner if inner else p))
        rows.sort(key=lambda r: r[0], reverse=True)
        yield from rows

    def stored_ids(self) -> list[str]:
        return sorted(p.name for p in self.shoots_dir.iterdir() if p.is_dir() and SHOT_ID.match(p.name))


#: The longest damage line a listing carries (a problem quotes the bad value, which may be long).
_DAMAGE_CHARS = 240


def checked_manifest(shoot: Path) -> tuple[dict[str, Any] | None, str | None]:
    """The manifest of shoot folder ``shoot``: ``(its JSON, None)`` when it reads and passes the schema
    (:func:`recon.shoot.read_manifest`), ``(None, why)`` when it is damaged — ``why`` one line naming the file
    and the first problem (``manifest.json: cameras must be a non-empty list``) — and ``(None, None)`` when
    there is none yet (a shot being taken, a failed shot that stored nothing)."""
    path = shoot / MANIFEST_NAME
    if not path.is_file():
        return None, None
    problems: list[str] = []
    read = read_manifest(path, problems)
    if read is not None and not problems:
        return read[0], None
    return None, _damage_line(problems or [f"{MANIFEST_NAME} is unusable"])


def _damage_line(problems: list[str]) -> str:
    first = " ".join(problems[0].split())
    for prefix in ("manifest: ", f"{MANIFEST_NAME} is ", f"{MANIFEST_NAME} "):
        if first.startswith(prefix):
            first = first[len(prefix):]
            break
    more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
    line = f"{MANIFEST_NAME}: {first}"
    if len(line) + len(more) > _DAMAGE_CHARS:
        line = line[: _DAMAGE_CHARS - len(more) - 1] + "…"
    return line + more


def _read_journal(path: Path) -> Any:
    """A journal's JSON; ValueError (as for any unreadable journal) when it is nested deeper than a journal
    can be (the decoder would otherwise raise RecursionError)."""
    try:
        return parse_bounded(json.loads, path.read_text(encoding="utf-8"))
    except NestedTooDeep as exc:
        raise NestedTooDeep(f"{path.name} is {exc}") from None


def manifest_status(shoot: Path) -> str | None:
    """The ``status`` of the manifest in shoot folder ``shoot`` (None if it is missing or damaged)."""
    manifest, _ = checked_manifest(shoot)
    return None if manifest is None else str(manifest["status"])


def manifest_missing(shoot: Path) -> dict[str, str]:
    """Serial -> why, for every camera the manifest in ``shoot`` names as not ``ok`` ({} if it is missing or damaged)."""
    manifest, _ = checked_manifest(shoot)
    cams = [] if manifest is None else manifest["cameras"]
    return {c["serial"]: c.get("error") or c["status"] for c in cams if c["status"] != "ok"}

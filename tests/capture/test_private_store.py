"""The store is private: folders 0750, files 0640 (and the configured group) whatever the umask, repaired at start."""

from __future__ import annotations

import grp
import logging
import os
import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from capture.daemon import Daemon
from capture.devices import RigDevices
from capture.events import EventBus
from capture.files import DIR_MODE, FILE_MODE, SECRET_MODE, Privacy
from capture.queue import PipelineQueue
from capture.state import ShotState
from capture.store import ShootStore, StoreError, atomic_write_bytes
from rig.config import parse_rig_config
from rig.errors import ConfigError
from tests.capture.fakes import FakeRig, rig_config


def _wrong_modes(root: Path, gid: int | None = None) -> list[str]:
    """Every path under ``root`` (itself included) whose mode (or group, when ``gid`` is given) is not private."""
    bad = []
    for p in [root, *root.rglob("*")]:
        st = p.lstat()
        if stat.S_ISLNK(st.st_mode):
            continue
        want = DIR_MODE if stat.S_ISDIR(st.st_mode) else FILE_MODE
        if stat.S_IMODE(st.st_mode) != want or (gid is not None and st.st_gid != gid):
            bad.append(f"{p.relative_to(root)}: {stat.S_IMODE(st.st_mode):o} gid {st.st_gid}")
    return bad


def _a_group() -> str:
    """A group this process may give its files to: another one than its own where it can, so chgrp shows."""
    primary = os.getgid()
    if os.geteuid() == 0:
        others = [g.gr_gid for g in grp.getgrall() if g.gr_gid != primary]
    else:
        others = [g for g in os.getgroups() if g != primary]
    return grp.getgrgid(others[0] if others else primary).gr_name


def _writes_outputs(shoot_dir: Path, progress: Any, **kw: Any) -> dict[str, Any]:
    """A pipeline that writes its outputs the way recon's does: plain mkdir and write_text (the umask's modes)."""
    (shoot_dir / "hair").mkdir(exist_ok=True)
    (shoot_dir / "hair" / "hairstyle.json").write_text("{}\n", encoding="utf-8")
    return {"shoot": shoot_dir.name}


@pytest.fixture
def umask() -> Iterator[Callable[[int], None]]:
    old = os.umask(0o022)
    os.umask(old)

    def set_umask(mask: int) -> None:
        os.umask(mask)

    yield set_umask
    os.umask(old)


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Callable[..., Daemon]]:
    made: list[Daemon] = []

    def make(group: str | None = None) -> Daemon:
        config = rig_config(tmp_path, 4)
        rig = FakeRig(config, tmp_path / "cards")
        store = ShootStore(config.store_dir, group=group)
        events = EventBus()
        queue = PipelineQueue(store.queue_path, _writes_outputs, events=events, privacy=store.privacy)
        d = Daemon(config, RigDevices(config, rig.trigger, rig.cameras), store, queue, events)
        made.append(d)
        return d.start()

    yield make
    for d in made:
        d.stop()


@pytest.mark.parametrize("mask", [0o022, 0o000])
def test_a_shot_through_the_daemon_leaves_only_private_paths(daemon, umask, mask: int) -> None:
    umask(mask)
    d = daemon()
    r = d.shoot_and_wait(20)
    assert r.state is ShotState.STORED and r.status == "complete"
    assert d.queue.wait_idle(10) and d.queue.latest_for(r.shot_id).state == "done"
    root = d.store.root
    names = {p.relative_to(root).as_posix() for p in root.rglob("*")}
    # the paths that matter are there: frames, manifest, calibration copy, queue database, pipeline outputs
    shoot = f"shoots/{r.shot_id}"
    assert {f"{shoot}/manifest.json", f"{shoot}/images", f"{shoot}/calibration", f"{shoot}/hair/hairstyle.json",
            "pipeline.sqlite"} <= names
    assert sum(n.startswith(f"{shoot}/images/") for n in names) == 4
    assert _wrong_modes(root) == []


def test_a_failed_shot_and_its_rejected_frames_are_private(daemon, umask) -> None:
    umask(0o000)
    d = daemon()
    st = d.store.begin(d.store.new_id(), {"state": "idle", "history": [], "cameras": {}})
    st.write_rejected("pos01_X.jpg", b"not a jpeg")
    moved = d.store.fail(st)
    assert (moved / "journal.json").is_file() and (moved / "shoot" / "rejected" / "pos01_X.jpg").is_file()
    assert _wrong_modes(d.store.root) == []


def test_repair_at_start_fixes_modes_and_logs_how_many(tmp_path: Path, daemon, caplog) -> None:
    store = ShootStore(tmp_path / "store")
    shoot = store.shoots_dir / "20260101-000000-abcd"
    shoot.mkdir()
    os.chmod(shoot, 0o777)
    loose = store.root / "notes.txt"
    loose.write_text("x")
    os.chmod(loose, 0o666)
    outside = tmp_path / "outside.txt"
    outside.write_text("x")
    os.chmod(outside, 0o644)
    (store.root / "link").symlink_to(outside)
    assert len(_wrong_modes(store.root)) == 2
    with caplog.at_level(logging.INFO, logger="capture.store"):
        d = daemon()
    # the daemon queues the unqueued shoot above for the pipeline, whose fake writes outputs the ordinary way
    # and has them repaired when its job ends: look once that is over
    assert d.queue.wait_idle(10)
    assert _wrong_modes(store.root) == []
    assert stat.S_IMODE(outside.stat().st_mode) == 0o644  # a link is never followed
    assert any("repaired the mode or group of 2 path(s)" in r.getMessage() for r in caplog.records)
    assert store.repair_modes() == 0


def test_a_rig_config_at_the_top_of_the_store_is_the_owners_alone(tmp_path: Path, daemon, umask) -> None:
    """A config there holds the API's hashes: 0600 when written as a secret, and repaired to 0600 at start (a
    TOML file elsewhere in the store is an ordinary 0640 file)."""
    umask(0o000)
    store = ShootStore(tmp_path / "store")
    written = store.root / "mock-rig.toml"
    atomic_write_bytes(written, b"rig_id = 'x'\n", secret=True)
    assert stat.S_IMODE(written.stat().st_mode) == SECRET_MODE
    loose = store.root / "rig.toml"
    loose.write_text("rig_id = 'x'\n")
    os.chmod(loose, 0o644)
    deeper = store.root / "calibrations" / "layout.toml"
    deeper.parent.mkdir()
    deeper.write_text("x = 1\n")
    d = daemon()
    assert d.queue.wait_idle(10)
    assert [stat.S_IMODE(p.stat().st_mode) for p in (written, loose, deeper)] == [SECRET_MODE, SECRET_MODE, FILE_MODE]
    assert stat.S_IMODE(d.store.queue_path.stat().st_mode) == FILE_MODE


def test_the_configured_group_owns_every_path(daemon, umask) -> None:
    umask(0o022)
    group = _a_group()
    gid = grp.getgrnam(group).gr_gid
    d = daemon(group=group)
    r = d.shoot_and_wait(20)
    assert r.state is ShotState.STORED
    assert d.queue.wait_idle(10)
    assert _wrong_modes(d.store.root, gid) == []
    wal = d.store.queue_path.with_name("pipeline.sqlite-wal")
    assert wal.exists() and wal.stat().st_gid == gid


def test_an_unknown_group_is_a_config_error_naming_it(tmp_path: Path) -> None:
    text = (f'rig_id = "a"\n[store]\npath = "{tmp_path}"\ngroup = "no-such-group-zq"\n'
            '[[camera]]\nserial = "A1"\nposition = 0\n')
    with pytest.raises(ConfigError, match=r"store\.group: no group 'no-such-group-zq' on this machine"):
        parse_rig_config(text)
    with pytest.raises(StoreError, match="no group 'no-such-group-zq'"):
        ShootStore(tmp_path / "store", group="no-such-group-zq")
    ok = parse_rig_config(text.replace("no-such-group-zq", grp.getgrgid(os.getgid()).gr_name))
    assert ok.store_group == grp.getgrgid(os.getgid()).gr_name


def test_privacy_mkdir_makes_every_missing_ancestor_private(tmp_path: Path, umask) -> None:
    umask(0o000)
    Privacy().mkdir(tmp_path / "a" / "b" / "c", parents=True)
    assert [stat.S_IMODE((tmp_path / p).stat().st_mode) for p in ("a", "a/b", "a/b/c")] == [DIR_MODE] * 3
    with pytest.raises(FileExistsError):
        Privacy().mkdir(tmp_path / "a")
    with pytest.raises(FileNotFoundError):
        Privacy().mkdir(tmp_path / "x" / "y")


def test_a_path_it_may_not_change_is_logged_and_the_rest_repaired(tmp_path: Path, monkeypatch, caplog) -> None:
    root = tmp_path / "store"
    (root / "a").mkdir(parents=True)
    for name in ("foreign.jpg", "mine.jpg"):
        (root / "a" / name).write_bytes(b"x")
        os.chmod(root / "a" / name, 0o644)
    real_chmod = os.chmod

    def chmod(path: Any, mode: int, **kw: Any) -> None:
        if Path(path).name == "foreign.jpg":
            raise PermissionError(1, "Operation not permitted")
        real_chmod(path, mode, **kw)

    monkeypatch.setattr("capture.files.os.chmod", chmod)
    with caplog.at_level(logging.WARNING, logger="capture.files"):
        assert Privacy().repair(root) == 3  # root, a, mine.jpg
    assert _wrong_modes(root) == [f"a/foreign.jpg: 644 gid {(root / 'a' / 'foreign.jpg').stat().st_gid}"]
    assert any("cannot make 1 path(s) private (first: " in r.getMessage() and "foreign.jpg" in r.getMessage()
               for r in caplog.records)


def test_the_queue_repairs_job_outputs_inside_its_store_only(tmp_path: Path, umask) -> None:
    umask(0o022)
    store = ShootStore(tmp_path / "store")
    inside, outside = store.shoots_dir / "20260101-000000-abcd", tmp_path / "elsewhere"
    inside.mkdir()
    outside.mkdir()
    q = PipelineQueue(store.queue_path, _writes_outputs, privacy=store.privacy)
    q.start()
    try:
        q.enqueue(inside.name, inside)
        q.enqueue("other", outside)
        assert q.wait_idle(10)
    finally:
        q.stop()
    assert _wrong_modes(inside) == []
    assert stat.S_IMODE((outside / "hair" / "hairstyle.json").stat().st_mode) == 0o644
    assert stat.S_IMODE(outside.stat().st_mode) == 0o755

"""A failed command leaves no store folder it created behind; it never removes one that was there, or one with a shot."""

from __future__ import annotations

import socket
import tempfile
from pathlib import Path

import pytest

from capture.errors import CaptureError
from tests.capture.fakes import write_recorded_shoot
from ui.cli import EXIT_USER_ERROR, main
from ui.commands import own_store


@pytest.fixture
def recorded(tmp_path: Path) -> Path:
    return write_recorded_shoot(tmp_path / "recorded", 3)


def test_a_mock_daemon_that_cannot_listen_leaves_no_temporary_store(recorded: Path, tmp_path: Path, monkeypatch,
                                                                    capsys) -> None:
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    try:
        code = main(["daemon", "--mock", str(recorded), "--port", str(taken.getsockname()[1])])
    finally:
        taken.close()
    assert code == EXIT_USER_ERROR and "cannot listen on 127.0.0.1:" in capsys.readouterr().err
    assert list(temp.iterdir()) == []  # the temporary store (with its mock-rig.toml) is gone


def test_a_replay_that_fails_after_making_its_store_removes_it(recorded: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    import capture.daemon

    made: list[Path] = []

    def start(self) -> None:
        made.append(Path(self.store.root))
        raise CaptureError("the trigger did not answer")

    monkeypatch.setattr(capture.daemon.Daemon, "start", start)
    store = tmp_path / "new-store"
    assert main(["replay", str(recorded), "--store", str(store)]) == EXIT_USER_ERROR
    assert "the trigger did not answer" in capsys.readouterr().err
    assert made == [store] and not store.exists()
    # a store that was there before the command stays
    old = tmp_path / "old-store"
    old.mkdir()
    assert main(["replay", str(recorded), "--store", str(old)]) == EXIT_USER_ERROR
    assert old.is_dir() and (old / "shoots").is_dir()


def test_own_store_keeps_a_store_with_a_shot_and_removes_an_unused_temporary_one(tmp_path: Path, monkeypatch) -> None:
    with pytest.raises(RuntimeError), own_store(tmp_path / "s") as root:
        (root / "failed" / "20260101-000000-abcd").mkdir(parents=True)
        raise RuntimeError("after the shot")
    assert (tmp_path / "s" / "failed" / "20260101-000000-abcd").is_dir()
    with own_store(tmp_path / "ok") as root:
        root.mkdir()
    assert root.is_dir()  # a store the user named stays after a success
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with own_store(None) as temp:
        assert temp.is_dir() and temp.parent == tmp_path
    assert not temp.exists()  # an unused temporary store goes even on success

"""The one progress display of the long commands (ui.progress): plain lines when piped, rich bars on a terminal."""

from __future__ import annotations

import io
import logging
import os
import re
import threading
import time

from hairfit.progress import Progress, steps
from ui.progress import ProgressDisplay


def test_piped_it_writes_plain_lines_a_start_each_quarter_and_an_end() -> None:
    out = io.StringIO()
    with ProgressDisplay(out) as show:
        for f in (0.0, 0.1, 0.3, 0.6, 0.99, 1.0, 1.0):
            show("stereo", f, "view03" if f < 1 else "")
        show("cloud", None, "fusion")
        show("cloud", 7.0, "done in 2.0 s")  # clamped to 1
    lines = out.getvalue().splitlines()
    assert lines[:5] == ["stereo: started (view03)", "stereo: 25 % view03", "stereo: 50 % view03", "stereo: 75 % view03",
                         lines[4]]
    assert re.fullmatch(r"stereo: done in \d+\.\d s", lines[4])
    assert lines[5:] == ["cloud: started (fusion)", "cloud: done in 2.0 s"]
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()


def test_piped_a_stage_reported_again_after_another_starts_again() -> None:
    out = io.StringIO()
    show = ProgressDisplay(out)
    show("hair", 1.0, "grown")
    show("render", 0.5)
    show("hair", 1.0, "grown")
    show.close()
    assert out.getvalue().splitlines() == ["hair: started (grown)", "hair: grown", "render: started", "render: 50 %",
                                           "hair: started (grown)", "hair: grown"]


def _read_all(fd: int, sink: list[bytes]) -> None:
    while True:
        try:
            chunk = os.read(fd, 65536)
        except OSError:  # the other end closed
            return
        if not chunk:
            return
        sink.append(chunk)


def test_on_a_terminal_it_draws_rich_bars_with_a_percentage_and_logs_above_them() -> None:
    master, slave = os.openpty()
    got: list[bytes] = []
    reader = threading.Thread(target=_read_all, args=(master, got), daemon=True)
    reader.start()
    term = open(slave, "w", encoding="utf-8")  # the pty end the display writes to; closed below
    handler = logging.StreamHandler(term)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with ProgressDisplay(term) as show:
            assert show.tty
            show("segment", 0.42, "view03.png")
            time.sleep(0.3)  # the bars are redrawn ten times a second
            logging.getLogger("test").warning("a log record while the bars are up")
            assert handler.stream is not term  # moved above the bars
            show("orient", 0.5, "view07.png")
            time.sleep(0.3)
        assert handler.stream is term  # given back
    finally:
        root.removeHandler(handler)
        term.close()
    reader.join(5)
    os.close(master)
    text = b"".join(got).decode("utf-8", "replace")
    plain = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text)
    assert "\x1b[" in text  # a terminal: colours and cursor movement
    assert re.search(r"segment +\S+ +42%", plain) and "view03.png" in plain
    assert re.search(r"orient +\S+ +50%", plain) and "view07.png" in plain
    assert re.search(r"segment +\S+ +100%", plain)  # a new stage ends the one before
    assert "a log record while the bars are up" in plain
    assert "segment: started" not in plain  # not the plain-line form


def test_it_is_a_hairfit_progress_sink() -> None:
    out = io.StringIO()
    show: Progress = ProgressDisplay(out)
    steps(show, "examples", 3, 4, "db 3")
    assert out.getvalue().splitlines() == ["examples: started (db 3)", "examples: 75 % db 3"]


def test_tty_can_be_forced_either_way() -> None:
    out = io.StringIO()
    show = ProgressDisplay(out, tty=True)
    show("fit", 0.25, "")
    show.close()
    assert "25%" in out.getvalue()
    show.close()  # closing twice is harmless
    assert not ProgressDisplay(io.StringIO()).tty

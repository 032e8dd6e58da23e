"""``hairbooth replay --nodes N``: the mock rig over N real capture-node processes on the loopback (issue 21)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from recon.shoot import load_shoot
from tests.capture.fakes import write_recorded_shoot
from ui.cli import main

pytestmark = pytest.mark.slow


def _stored(capsys) -> tuple[Path, str]:
    out = capsys.readouterr().out
    return Path(out.strip().splitlines()[-1]), out


def test_66_cameras_over_3_nodes_are_all_stored_each_naming_its_node(tmp_path: Path, capsys) -> None:
    recorded = write_recorded_shoot(tmp_path / "rec", 66)
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--nodes", "3"]) == 0
    folder, out = _stored(capsys)
    m = load_shoot(folder).manifest  # checksums verified
    assert m.status == "complete" and len(m.ok_cameras) == 66
    assert {c.node for c in m.cameras if c.position <= 22} == {"node1"}
    assert {c.node for c in m.cameras if c.position > 44} == {"node3"}
    nodes = m.capture["nodes"]
    assert sorted(nodes) == ["node1", "node2", "node3"] and all(n["state"] == "up" for n in nodes.values())
    assert all(abs(n["clock"]["offset_s"]) < 0.5 and n["clock"]["rtt_s"] > 0 for n in nodes.values())
    assert "node node2: up" in out and "cameras 23-44" in out
    # every frame's exposure checked: by its X-contact (the nodes send the bodies' closures back to the booth
    # host's feedback inputs; on a loaded host some arrive after the 500 ms window) or else its EXIF time
    assert {c.sync for c in m.cameras} <= {"feedback", "exif"} and "feedback" in {c.sync for c in m.cameras}


def test_a_node_down_at_arm_leaves_a_partial_shoot_naming_the_node_and_its_cameras(tmp_path: Path, capsys) -> None:
    recorded = write_recorded_shoot(tmp_path / "rec", 66)
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--nodes", "3", "--fault", "node-down:2"]) == 0
    folder, out = _stored(capsys)
    m = load_shoot(folder).manifest  # the other nodes' frames intact: every checksum verified
    assert m.status == "partial" and len(m.ok_cameras) == 44
    assert all(c.sha256 and c.size for c in m.ok_cameras)
    down = [c for c in m.cameras if c.status != "ok"]
    assert [c.position for c in down] == list(range(23, 45)) and {c.node for c in down} == {"node2"}
    assert all("its capture node node2 is down" in (c.error or "") for c in down)
    n2 = m.capture["nodes"]["node2"]
    assert n2["state"] == "down" and "unreachable" in n2["error"] and n2["positions"] == list(range(23, 45))
    assert m.capture["nodes"]["node1"]["state"] == "up"
    raw = json.loads((folder / "manifest.json").read_text())
    assert sorted(raw["capture"]["missing"]) == [f"SNR{p:04d}" for p in range(23, 45)]
    assert "node node2: DOWN" in out and "cameras 23-44 are missing" in out


def test_a_node_killed_mid_transfer_and_restarted_hands_over_the_frames_on_its_cards(tmp_path: Path, capsys) -> None:
    """SIGKILL of node 2 right after the trigger, while the other nodes' frames are transferred; it is started
    again 1 s later on its port: the shot waits for its cameras to be re-bound and fetches this shot's frames
    from their cards (each with its sync: the bodies' clocks and card times survived the node)."""
    recorded = write_recorded_shoot(tmp_path / "rec", 9)
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--nodes", "3",
                 "--fault", "node-restart:2:1"]) == 0
    folder, _ = _stored(capsys)
    m = load_shoot(folder).manifest
    assert m.status == "complete" and len(m.ok_cameras) == 9
    rebound = m.capture["reconnected"]
    assert sorted(v["position"] for v in rebound.values()) == [4, 5, 6]
    assert all(v["port"].startswith("node:node2/") for v in rebound.values())


def test_node_faults_are_checked(tmp_path: Path, capsys) -> None:
    recorded = write_recorded_shoot(tmp_path / "rec", 3)
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--fault", "node-down:2"]) == 2
    assert "need --nodes N" in capsys.readouterr().err
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--nodes", "2", "--fault", "node-down:x"]) == 2
    assert "must be node-down:K" in capsys.readouterr().err
    assert main(["replay", str(recorded), "--store", str(tmp_path / "s"), "--nodes", "9"]) == 2
    assert "--nodes must be 1..3" in capsys.readouterr().err


def test_kill_9_of_the_daemon_mid_shot_then_a_restart_fetches_the_rest_through_the_nodes(tmp_path: Path) -> None:
    """The nodes (here: this test's children) outlive a daemon killed with SIGKILL after two frames were stored;
    the restarted daemon resumes the shot and fetches the other frames from the cards through the nodes."""
    import os
    import signal
    import subprocess
    import sys

    from ui.nodes import start_mock_nodes
    from ui.wiring import mock_config_toml

    root = Path(__file__).resolve().parents[2]
    recorded = write_recorded_shoot(tmp_path / "rec", 6)
    _, nodes = start_mock_nodes(mock_config_toml(recorded, tmp_path / "store"), 2, source="test", base_dir=recorded,
                                work=tmp_path / "nodes")
    try:
        rig = tmp_path / "rig.toml"
        rig.write_text(nodes.rig_toml)
        env = {**os.environ, "PYTHONPATH": str(root)}
        child = [sys.executable, "-m", "tests.ui.node_daemon_child", str(rig)]
        proc = subprocess.Popen([*child, "hold:frame-2"], cwd=root, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        try:
            assert proc.stdout is not None
            seen: list[str] = []
            for line in proc.stdout:
                seen.append(line.strip())
                if line.strip() == "HOLD":
                    break
            assert seen[-1] == "HOLD", seen
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        out = subprocess.run([*child, "restart"], cwd=root, env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-2000:]
        res = json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        nodes.close()
    (r,) = res["resumed"]
    assert r["state"] == "stored" and res["stored"] == [r["id"]] and res["staging"] == []
    m = load_shoot(tmp_path / "store" / "shoots" / r["id"]).manifest
    assert m.status == "complete" and len(m.ok_cameras) == 6 and {c.node for c in m.cameras} == {"node1", "node2"}
    assert "resuming" in [h["state"] for h in m.capture["history"]]


def test_a_node_over_tls_is_reached_with_its_ca_and_refused_without(tmp_path: Path) -> None:
    """``hairbooth node`` with tls_cert / tls_key: the daemon's client checks the certificate against ca_file."""
    import os
    import shutil
    import subprocess
    import sys
    import time

    from rig.cameras.remote import NodeClient, RemoteCamera
    from rig.errors import CameraDisconnected
    from rig.secrets import hash_secret, new_token

    if shutil.which("openssl") is None:
        pytest.skip("no openssl to make a certificate")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
                    "-days", "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)
    recorded = write_recorded_shoot(tmp_path / "rec", 2)
    token = new_token()
    conf = tmp_path / "node.toml"
    conf.write_text(f"""[node]
name = "tls1"
port = 0
token_hash = "{hash_secret(token)}"
tls_cert = "{cert}"
tls_key = "{key}"
spool_dir = "{tmp_path / 'spool'}"
[cameras]
backend = "replay"
[cameras.replay]
shoot_dir = "{recorded}"
[[camera]]
serial = "SNR0001"
position = 1
""")
    ready = tmp_path / "ready.json"
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, "-m", "ui.cli", "node", "--config", str(conf), "--ready-file", str(ready)],
                            cwd=root, env={**os.environ, "PYTHONPATH": str(root)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not ready.is_file():
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:] if proc.stderr else ""
            assert time.monotonic() < deadline
            time.sleep(0.1)
        url = json.loads(ready.read_text())["url"]
        assert url.startswith("https://127.0.0.1:")
        cam = RemoteCamera(NodeClient("tls1", url, token, ca_file=cert), "SNR0001")
        cam.open()
        assert cam.status().serial == "SNR0001"
        with pytest.raises(CameraDisconnected, match="CERTIFICATE_VERIFY_FAILED"):
            RemoteCamera(NodeClient("tls1", url, token), "SNR0001").status()
        with pytest.raises(CameraDisconnected, match="tls1"):
            RemoteCamera(NodeClient("tls1", url.replace("https", "http"), token), "SNR0001").status()
    finally:
        proc.terminate()
        proc.wait(20)

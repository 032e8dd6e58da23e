"""Capture nodes, wired: the daemon's remote cameras, a node's own cameras, and mock nodes on the loopback.

- :func:`remote_cameras`: a :class:`~rig.cameras.remote.RemoteCamera` for every camera a ``[[node]]`` of the rig
  config lists, one :class:`~rig.cameras.remote.NodeClient` per node (its token from ``token_env`` /
  ``token_file``); :func:`node_presence` is their hot-plug scan (a node that answers lists its cameras);
  :class:`NodeRelease` carries a simulated trigger's release to mock nodes and their bodies' X-contacts back.
- :func:`build_node`: the cameras of a node config (``hairbooth node``): real adapters, or replay cameras
  serving a recorded shoot (then the node has the mock release route).
- :class:`MockNodes`: ``--nodes N`` of ``hairbooth replay`` / ``hairbooth daemon --mock``: the mock rig's cameras
  split in position order over N real ``hairbooth node`` processes on 127.0.0.1 (random free ports, their own
  tokens), stopped and removed on :meth:`MockNodes.close` (and killed with this process: ``PR_SET_PDEATHSIG``).
  The fault ``node-down:K`` kills node K when a shot begins (before its arm); ``node-restart:K[:S]`` kills it
  with SIGKILL right after the trigger fired (the other nodes' frames are being transferred, its own are on
  their way) and starts it again S seconds later (default 1) on the same port, its bodies' cards as they were.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from capture.errors import CaptureError
from rig.cameras.base import Camera
from rig.config import RigConfig, parse_rig_config
from rig.errors import CameraError, ConfigError

__all__ = ["NODE_FAULTS", "MockNodes", "NodeFault", "NodeRelease", "build_node", "node_presence", "parse_node_fault",
           "remote_cameras", "start_mock_nodes"]

log = logging.getLogger(__name__)

NODE_FAULTS = ("node-down", "node-restart")
#: how long mock nodes may take to start (s): a Python process importing numpy, OpenCV and FastAPI on a busy host
NODE_START_S = 300.0


# ---------------------------------------------------------------------------------------------- daemon side
def node_token_problems(config: RigConfig, environ: Mapping[str, str] | None = None) -> list[str]:
    """Each ``[[node]]`` whose token cannot be read, one line naming its key."""
    from rig.cameras.remote import read_token

    out = []
    for i, n in enumerate(config.nodes):
        try:
            read_token(n.name, token_env=n.token_env, token_file=n.token_file, environ=environ)
        except ConfigError as exc:
            out += [f"node[{i}] ({n.name}).{p}" for p in exc.problems]
    return out


def remote_cameras(config: RigConfig) -> tuple[dict[str, Camera], dict[str, Any]]:
    """``(serial -> RemoteCamera, node name -> NodeClient)`` for every camera on a node of ``config``."""
    from rig.cameras.remote import NodeClient, RemoteCamera, read_token

    cams: dict[str, Camera] = {}
    clients: dict[str, Any] = {}
    for n in config.nodes:
        token = read_token(n.name, token_env=n.token_env, token_file=n.token_file)
        client = NodeClient(n.name, n.url, token, ca_file=n.ca_file, request_s=float(n.request_s))
        clients[n.name] = client
        for s in n.cameras:
            e = config.camera_by_serial(s)
            cams[s] = RemoteCamera(client, s, bus=e.bus, position=e.position)
    return cams, clients


def node_presence(clients: Mapping[str, Any], cameras: Mapping[str, Any],
                  local: Callable[[], set[str] | None] | None) -> Callable[[], set[str] | None]:
    """The hot-plug scan of a rig with nodes: the remote cameras of every node that answers its health (listed
    there), and the local backend's ports (``local``; without one, the local cameras' own ports: they are
    only retried, never marked gone by this scan)."""
    local_cams = [c for c in cameras.values() if getattr(c, "node", None) is None]

    def scan() -> set[str] | None:
        present: set[str] = set()
        if local is not None:
            got = local()
            if got is None and local_cams:
                return None
            present |= got or set()
        else:
            present |= {str(getattr(c, "port", "")) for c in local_cams if getattr(c, "port", None)}
        for name, client in clients.items():
            try:
                h = client.health()
            except CameraError:
                continue
            present |= {f"node:{name}/{c['serial']}" for c in h.get("cameras", ())}
        return present

    return scan


class NodeRelease:
    """A simulated trigger's release sent to every mock node (``POST /v1/mock/release``, in parallel); each
    node's X-contact closures are handed to :attr:`on_exposure` (the simulated feedback inputs)."""

    def __init__(self, clients: Mapping[str, Any]) -> None:
        self.clients = dict(clients)
        self.on_exposure: Callable[[int, int], None] | None = None
        self._pool = ThreadPoolExecutor(max_workers=4 * max(1, len(self.clients)), thread_name_prefix="node-release")

    def on_release(self, channels: tuple[int, ...], t_ns: int) -> None:
        """Sent without waiting: the trigger adapter asserts its next lines on time (each node's bodies expose
        from ``t_ns``, whenever the message arrives), and the contacts are scheduled at their own times."""
        for name, client in self.clients.items():
            self._pool.submit(self._send, name, client, tuple(channels), int(t_ns))

    def _send(self, name: str, client: Any, channels: tuple[int, ...], t_ns: int) -> None:
        try:
            ans = client.call(f"node-{name}", "POST", "/v1/mock/release", json={"channels": list(channels), "t_ns": t_ns},
                              timeout_s=5.0)
        except CameraError as exc:  # a node that is down takes no picture: its cameras fail on their own
            log.warning("trigger release to node %s: %s", name, exc.problem)
            return
        if self.on_exposure is not None:
            for ch, t in ans.get("contacts", []):
                self.on_exposure(int(ch), int(t))

    def close(self) -> None:
        self._pool.shutdown(wait=False)


# ---------------------------------------------------------------------------------------------- node side
def build_node(config: Any) -> tuple[Any, dict[str, Any]]:
    """The :class:`~capture.node.NodeCameras` of a node config (:class:`rig.config.node.NodeConfig`) and, for
    replay cameras, the mock hooks of :func:`capture.node.create_node_app`: ``on_release`` (``(channels, t_ns)
    -> [(channel, t_ns) of each X-contact]``) and ``mock_buses``."""
    from capture.node import NodeCameras

    cb = config.cameras
    closers: list[Callable[[], None]] = []
    hooks: dict[str, Any] = {}
    if cb.backend == "replay":
        from hwmocks.devices.replay import ReplayRig
        from hwmocks.errors import MockError

        rp = cb.replay
        if rp is None or rp.shoot_dir is None:
            raise ConfigError(config.source, ["cameras.replay.shoot_dir: missing (the replay cameras need a recorded shoot)"])
        try:
            replay = ReplayRig(rp.shoot_dir, config.camera, shutter_lag_ms=rp.shutter_lag_ms,
                               shutter_jitter_ms=rp.shutter_jitter_ms, body_lag_spread_ms=rp.body_lag_spread_ms,
                               processing_s=rp.processing_s, processing_jitter_s=rp.processing_jitter_s,
                               event_slot_s=rp.event_slot_s, clock_offset_max_s=rp.clock_offset_max_s,
                               clock_drift_ppm=rp.clock_drift_ppm, bus_mb_per_s=rp.bus_mb_per_s, seed=rp.seed,
                               frame_scale=rp.frame_scale, old_frames=2, card_dir=config.node.replay_cards_dir)
        except MockError as exc:
            raise ConfigError(config.source, [f"cameras.replay.shoot_dir: {exc}"]) from None
        cameras: dict[str, Camera] = {c.serial: c for c in replay.cameras}
        lock = threading.Lock()

        def on_release(channels: tuple[int, ...], t_ns: int) -> list[tuple[int, int]]:
            contacts: list[tuple[int, int]] = []
            with lock:
                replay.on_exposure = lambda ch, t: contacts.append((ch, t))
                try:
                    replay.on_release(channels, t_ns)
                finally:
                    replay.on_exposure = None
            return contacts

        def buses(reset: bool = False) -> dict[str, Any]:
            if reset:
                for b in replay.buses.values():
                    b.first_start = None
            return {name: {"bytes": b.bytes_total, "transfers": b.transfers_total, "first_start": b.first_start,
                           "last_end": b.last_end, "mb_per_s": b.rate / 1e6} for name, b in replay.buses.items()}

        hooks = {"on_release": on_release, "mock_buses": buses}
    else:
        from rig.cameras.factory import build_camera

        cameras = {e.serial: build_camera(e, cb.backend) for e in config.camera}
    node = NodeCameras(config.node.name, cameras, config.camera, spool_dir=Path(config.node.spool_dir),
                       keepalive_s=float(cb.keepalive_s), max_downloads_per_bus=int(cb.max_downloads_per_bus),
                       open_s=float(config.timeouts.camera_open_s), download_s=float(config.timeouts.download_s),
                       closers=closers)
    return node, hooks


# ---------------------------------------------------------------------------------------------- faults
class NodeFault:
    """``node-down:K`` or ``node-restart:K[:S]`` (K: the node's number, 1..N)."""

    def __init__(self, kind: str, node: int, param: float | None = None) -> None:
        self.kind, self.node, self.param = kind, node, param

    def __str__(self) -> str:
        return f"{self.kind}:{self.node}" + (f":{self.param:g}" if self.param is not None else "")


def parse_node_fault(text: str) -> NodeFault | None:
    """A node fault from ``--fault`` text (None: not a node fault); :class:`CaptureError` when malformed."""
    parts = str(text).strip().split(":")
    if parts[0].lower() not in NODE_FAULTS:
        return None
    kind = parts[0].lower()
    ok = len(parts) in ((2,) if kind == "node-down" else (2, 3)) and parts[1].isdigit() and int(parts[1]) >= 1
    param = None
    if ok and len(parts) == 3:
        try:
            param = float(parts[2])
            ok = 0 < param <= 600
        except ValueError:
            ok = False
    if not ok:
        form = "node-down:K" if kind == "node-down" else "node-restart:K[:SECONDS]"
        raise CaptureError(f"fault {text!r} must be {form} (K: a node number from 1, with --nodes N)")
    return NodeFault(kind, int(parts[1]), param)


# ---------------------------------------------------------------------------------------------- mock nodes
def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class MockNodes:
    """N mock node processes (module docstring); ``names[k-1]``, ``urls[k-1]`` of node k."""

    def __init__(self, work: Path, configs: Sequence[Path], *, own_work: bool) -> None:
        self.work = work
        self.configs = list(configs)
        self.names = [f"node{k}" for k in range(1, len(configs) + 1)]
        self.procs: list[subprocess.Popen[bytes] | None] = [None] * len(configs)
        self.urls: list[str] = [""] * len(configs)
        self.ports: list[int] = [0] * len(configs)
        self._own_work = own_work
        self._closed = False
        #: the rig config (TOML) with the nodes' [[node]] entries, once started by start_mock_nodes
        self.rig_toml = ""
        self._lock = threading.Lock()
        self._timers: list[threading.Timer] = []
        self._spawner = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mock-node-spawner")
        self._log = open(work / "nodes.log", "ab")  # closed in close()

    def _spawn(self, k: int, port: int | None = None) -> Path:
        # on one long-lived thread: PR_SET_PDEATHSIG fires when the *thread* that forked the child ends
        return self._spawner.submit(self._spawn_now, k, port).result()

    def _spawn_now(self, k: int, port: int | None) -> Path:
        ready = self.work / f"node{k}.ready"
        ready.unlink(missing_ok=True)
        cmd = [sys.executable, "-m", "ui.cli", "node", "--config", str(self.configs[k - 1]), "--ready-file", str(ready)]
        if port:
            cmd += ["--port", str(port)]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                            *filter(None, [os.environ.get("PYTHONPATH")])])}
        self.procs[k - 1] = subprocess.Popen(cmd, stdout=self._log, stderr=self._log, stdin=subprocess.DEVNULL,
                                             env=env, preexec_fn=_die_with_parent)
        return ready

    def _await(self, readies: Mapping[int, Path], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        pending = dict(readies)
        while pending:
            for k, path in list(pending.items()):
                proc = self.procs[k - 1]
                if path.is_file():
                    try:
                        info = json.loads(path.read_text())
                    except (OSError, ValueError):
                        continue
                    self.urls[k - 1], self.ports[k - 1] = str(info["url"]), int(info["port"])
                    del pending[k]
                elif proc is not None and proc.poll() is not None:
                    raise CaptureError(f"mock node {k} exited with status {proc.returncode} before it listened "
                                       f"(its log: {self.work / 'nodes.log'})")
            if pending and time.monotonic() > deadline:
                raise CaptureError(f"mock node(s) {', '.join(map(str, pending))} did not start within {timeout_s:g} s")
            time.sleep(0.05)

    def start(self, timeout_s: float = NODE_START_S) -> MockNodes:
        readies = {k: self._spawn(k) for k in range(1, len(self.configs) + 1)}
        self._await(readies, timeout_s)
        return self

    def kill(self, k: int, sig: int = signal.SIGKILL) -> None:
        """Take node ``k`` down (SIGKILL by default: no clean-up, as a power cut)."""
        proc = self.procs[k - 1]
        if proc is not None and proc.poll() is None:
            log.warning("mock nodes: taking node %d down (signal %d)", k, sig)
            proc.send_signal(sig)
            proc.wait(10)

    def restart(self, k: int, timeout_s: float = NODE_START_S) -> None:
        """Start node ``k`` again on its port (its URL unchanged)."""
        with self._lock:
            if self._closed:
                return
            self.kill(k)
            ready = self._spawn(k, self.ports[k - 1])
        self._await({k: ready}, timeout_s)

    def restart_later(self, k: int, delay_s: float) -> None:
        """:meth:`restart` node ``k`` in ``delay_s`` seconds (on a timer :meth:`close` cancels)."""
        def go() -> None:
            try:
                self.restart(k)
            except CaptureError as exc:
                log.error("mock nodes: %s", exc)

        t = threading.Timer(delay_s, go)
        t.daemon = True
        self._timers.append(t)
        t.start()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for t in self._timers:
            t.cancel()
        for p in self.procs:
            if p is not None and p.poll() is None:
                p.terminate()
        for p in self.procs:
            if p is not None:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
        self._spawner.shutdown(wait=True)
        self._log.close()
        if self._own_work:
            shutil.rmtree(self.work, ignore_errors=True)


def _toml_str(v: Any) -> str:
    return json.dumps(str(v))


def start_mock_nodes(config_text: str, n: int, *, source: str, base_dir: Path, work: Path | None = None,
                     keep_cards: bool = False) -> tuple[RigConfig, MockNodes]:
    """Split the mock rig of ``config_text`` (:func:`ui.wiring.mock_config_toml`) over ``n`` node processes
    (module docstring); returns the rig config with their ``[[node]]`` entries, and the running nodes.
    ``keep_cards``: the replay bodies' cards are kept on disk (a node restarted by a fault finds its frames)."""
    import tomllib

    from rig.secrets import hash_secret, new_token

    base = parse_rig_config(config_text, source=source, base_dir=base_dir)
    cams = list(base.cameras)
    if not 1 <= n <= len(cams):
        raise CaptureError(f"--nodes must be 1..{len(cams)} (one camera per node at least), got {n}")
    doc = tomllib.loads(config_text)
    own = work is None
    root = Path(tempfile.mkdtemp(prefix="hairbooth-nodes-")) if work is None else work
    root.mkdir(parents=True, exist_ok=True)
    os.chmod(root, 0o700)
    chunks = [cams[len(cams) * i // n: len(cams) * (i + 1) // n] for i in range(n)]
    cb = base.camera_backend
    rp = cb.replay
    configs, tables = [], []
    for k, chunk in enumerate(chunks, start=1):
        token = new_token()
        token_file = root / f"node{k}.token"
        token_file.write_text(token + "\n", encoding="utf-8")
        os.chmod(token_file, 0o600)
        lines = ["[node]", f"name = \"node{k}\"", "host = \"127.0.0.1\"", "port = 0",
                 f"token_hash = {_toml_str(hash_secret(token))}", f"spool_dir = {_toml_str(root / f'node{k}')}",
                 *([f"replay_cards_dir = {_toml_str(root / f'node{k}-cards')}"] if keep_cards else []), "",
                 "[cameras]", f"backend = {_toml_str(cb.backend)}", f"max_downloads_per_bus = {cb.max_downloads_per_bus}",
                 f"keepalive_s = {cb.keepalive_s}", ""]
        settings = doc.get("cameras", {}).get("settings")
        if settings:
            lines.append("[cameras.settings]")
            lines += [f"{key} = {json.dumps(v)}" for key, v in settings.items()]
            lines.append("")
        if rp is not None:
            lines.append("[cameras.replay]")
            for key, v in rp.model_dump().items():
                if v is not None:
                    lines.append(f"{key} = {_toml_str(v) if isinstance(v, Path) else json.dumps(v)}")
            lines.append("")
        t = base.timeouts
        lines += ["[timeouts]", f"camera_open_s = {t.camera_open_s}", f"download_s = {t.download_s}", ""]
        for e in chunk:
            lines += ["[[camera]]", f"serial = {_toml_str(e.serial)}", f"position = {e.position}", f"bus = {_toml_str(e.bus)}"]
            if e.trigger_channel is not None:
                lines.append(f"trigger_channel = {e.trigger_channel}")
            lines.append("")
        path = root / f"node{k}.toml"
        path.write_text("\n".join(lines), encoding="utf-8")
        os.chmod(path, 0o600)
        configs.append(path)
        tables.append((k, chunk, token_file))
    nodes = MockNodes(root, configs, own_work=own)
    try:
        nodes.start()
        text = config_text.rstrip() + "\n"
        if keep_cards:  # a restarted node takes seconds to start (a Python process): the shot waits for it
            text = re.sub(r"^reconnect_s = .*$", "reconnect_s = 30.0", text, count=1, flags=re.M)
        for k, chunk, token_file in tables:
            serials = ", ".join(_toml_str(e.serial) for e in chunk)
            text += (f"\n[[node]]\nname = \"node{k}\"\nurl = {_toml_str(nodes.urls[k - 1])}\ncameras = [{serials}]\n"
                     f"token_file = {_toml_str(token_file)}\n")
        cfg = parse_rig_config(text, source=source, base_dir=base_dir)
        nodes.rig_toml = text
    except BaseException:
        nodes.close()
        raise
    return cfg, nodes


def node_fault_checkpoint(faults: Sequence[NodeFault], nodes: MockNodes) -> Callable[[str], None]:
    """The shot checkpoint that strikes ``faults`` on ``nodes`` (module docstring), each once."""
    pending = list(faults)
    for f in pending:
        if not 1 <= f.node <= len(nodes.names):
            raise CaptureError(f"fault {f}: no node {f.node} (--nodes {len(nodes.names)}: nodes 1..{len(nodes.names)})")

    def checkpoint(name: str) -> None:
        for f in list(pending):
            if f.kind == "node-down" and name == "begun":
                pending.remove(f)
                nodes.kill(f.node)
            elif f.kind == "node-restart" and name == "after-fire":
                pending.remove(f)
                nodes.kill(f.node)
                nodes.restart_later(f.node, 1.0 if f.param is None else f.param)

    return checkpoint

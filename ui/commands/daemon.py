"""``hairbooth daemon``: run the capture daemon and serve its HTTP API (see :mod:`capture.api`).

``--config rig.toml`` runs the rig of that file. ``--mock SHOOT_DIR`` runs a mock booth: a generated config
whose replay cameras serve that recorded shoot on a simulated trigger (the real daemon, trigger adapter and
worker code run; only the transports are simulated); it generates a booth and a console token and prints
them. Either way it prints the base URL first, then serves until Ctrl-C / SIGTERM (a running shot finishes
first). A store folder it created is removed again if the daemon fails to start; the temporary store of
``--mock`` without ``--store`` also when the daemon stops with no shot in it.

``--mock SHOOT_DIR --nodes N`` splits the mock booth's cameras over N capture-node processes on 127.0.0.1
(``hairbooth node``; real processes and sockets, stopped with the daemon); ``--fault node-down:K`` takes node K
down as the first shot begins, ``node-restart:K[:S]`` kills it right after the trigger and starts it again S s later.

``--no-pipeline``: capture only. Shots are stored and queued as usual, but no reconstruction runs in this
process: ``hairbooth worker --store DIR`` runs the queue (another process, or another user of the store's
group); the booth and console follow its jobs all the same.
"""

from __future__ import annotations

import argparse
import logging
import socket
from pathlib import Path
from typing import Any

from rig.config import TRIGGER_BACKENDS, load_rig_config
from rig.errors import ConfigError
from ui.commands import own_store

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("daemon", help="run the capture daemon and its HTTP API", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", type=Path, help="rig configuration (TOML)")
    src.add_argument("--mock", type=Path, metavar="SHOOT_DIR", help="run a mock booth replaying this recorded shoot")
    p.add_argument("--store", type=Path, help="shoot store folder (--mock; default: a new temporary folder)")
    p.add_argument("--host", help="listen address (default: the config's api.host; 127.0.0.1 for --mock)")
    p.add_argument("--port", type=int, help="listen port (default: the config's api.port; 8080 for --mock; 0: any free)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND:CAMERA",
                   help="--mock: inject a fault (e.g. drop:37, late:12:8, box-no-ack:A); repeatable")
    p.add_argument("--trigger", choices=TRIGGER_BACKENDS, default="gpiod",
                   help="--mock: the simulated trigger backend (default gpiod)")
    p.add_argument("--nodes", type=int, default=0, metavar="N",
                   help="--mock: split the cameras over N capture-node processes on 127.0.0.1")
    p.add_argument("--no-pipeline", action="store_true",
                   help="capture only: shots are stored and queued, the pipeline is run by `hairbooth worker --store …`")
    p.set_defaults(func=run)


def _bind(host: str, port: int) -> socket.socket:
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(fam, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(exc.errno, f"cannot listen on {host}:{port}: {exc.strerror}") from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def listen_problems(host: str) -> list[str]:
    """Whether the daemon could listen on ``host`` (any free port: whether the configured one is taken is only
    known when it starts)."""
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.bind((host, 0))
    except OSError as exc:
        return [f"api.host: cannot listen on {host}: {exc.strerror or exc}"]
    finally:
        sock.close()
    return []


def run(args: argparse.Namespace) -> int:
    from rig.secrets import new_token
    from ui.wiring import daemon_problems

    if args.mock is not None:
        from ui.nodes import node_fault_checkpoint, parse_node_fault

        node_faults = [f for f in (parse_node_fault(x) for x in args.fault) if f is not None]
        if node_faults and not args.nodes:
            from capture.errors import CaptureError

            raise CaptureError("node faults (node-down:K, node-restart:K) need --nodes N")
        faults = [x for x in args.fault if parse_node_fault(x) is None]
        with own_store(args.store) as store:
            tokens = {"booth": new_token(), "console": new_token()}
            cfg = _mock_config(args, store, tokens)
            if not args.nodes:
                return _run(args, cfg, tokens, faults=faults)
            from ui.nodes import start_mock_nodes

            cfg, nodes = start_mock_nodes(Path(cfg.source).read_text(encoding="utf-8"), args.nodes, source=cfg.source,
                                          base_dir=Path(args.mock).resolve(),
                                          keep_cards=any(f.kind == "node-restart" for f in node_faults))
            try:
                for name, url in zip(nodes.names, nodes.urls, strict=True):
                    print(f"  node {name}: {url}", flush=True)
                checkpoint = node_fault_checkpoint(node_faults, nodes) if node_faults else None
                return _run(args, cfg, tokens, faults=faults, checkpoint=checkpoint)
            finally:
                nodes.close()
    if args.nodes:
        from capture.errors import CaptureError

        raise CaptureError("--nodes is for a mock booth (--mock SHOOT_DIR); a real rig lists its [[node]]s")
    if args.fault:
        from capture.errors import CaptureError

        raise CaptureError("--fault is for a mock booth (--mock SHOOT_DIR)")
    cfg = load_rig_config(args.config)
    if args.store is not None:
        cfg = cfg.model_copy(update={"store_dir": args.store})
    problems = daemon_problems(cfg)  # before anything is created (build_daemon checks the same again)
    if problems:
        raise ConfigError(str(cfg.source), problems)
    with own_store(Path(cfg.store_dir)):
        return _run(args, cfg, {})


def _mock_config(args: argparse.Namespace, store: Path, tokens: dict[str, str]) -> Any:
    """The config of a mock booth replaying ``args.mock``, written to ``store/mock-rig.toml`` and read back."""
    from capture.files import PRIVATE
    from capture.store import atomic_write_bytes
    from ui.wiring import mock_config_toml

    text = mock_config_toml(args.mock, store, host=args.host or "127.0.0.1", port=args.port or 8080,
                            booth_token=tokens["booth"], console_token=tokens["console"], trigger_backend=args.trigger)
    PRIVATE.mkdir(store, parents=True, exist_ok=True)
    mock_file = store / "mock-rig.toml"
    # only hashes in it (the tokens are printed, not stored), yet the owner's alone: 0600 from its creation
    atomic_write_bytes(mock_file, text.encode("utf-8"), privacy=PRIVATE, secret=True)
    return load_rig_config(mock_file)


def _run(args: argparse.Namespace, cfg: Any, tokens: dict[str, str], *, faults: list[str] | None = None,
         checkpoint: Any = None) -> int:
    """Bind, build and start the daemon of ``cfg``, print where it is, serve until stopped."""
    from ui.wiring import build_daemon

    host = args.host or cfg.api.host
    port = cfg.api.port if args.port is None else args.port
    sock = _bind(host, port)
    port = sock.getsockname()[1]
    base = f"http://{host if ':' not in host else f'[{host}]'}:{port}"
    try:
        daemon = build_daemon(cfg, faults=args.fault if faults is None else faults, pipeline_worker=not args.no_pipeline,
                              checkpoint=checkpoint)
    except BaseException:
        sock.close()
        raise
    try:
        daemon.start()
        print(f"hairbooth daemon for rig {cfg.rig_id}: {base}", flush=True)
        print(f"  API:     {base}/api/health  (events: {base}/api/events, docs: {base}/api/docs)", flush=True)
        print(f"  booth:   {base}/booth", flush=True)
        print(f"  console: {base}/console", flush=True)
        print("  pairing: the booth page works once paired: type the booth token on it, or a code from the console's "
              "Booths tab", flush=True)
        print(f"  store:   {cfg.store_dir}", flush=True)
        if args.no_pipeline:
            print(f"  pipeline: not run here (--no-pipeline): hairbooth worker --store {cfg.store_dir}", flush=True)
        elif cfg.pipeline.scheduler is not None or cfg.pipeline.scheduler_file is not None:
            where = cfg.pipeline.scheduler or f"the scheduler of {cfg.pipeline.scheduler_file}"
            print(f"  pipeline: on the Dask cluster at {where}", flush=True)
        if tokens:
            print(f"  config:  {cfg.source}", flush=True)
        if tokens:
            print(f"  booth token:   {tokens['booth']}", flush=True)
            print(f"  console token: {tokens['console']}", flush=True)
        if daemon.calibration_error:
            print(f"  warning: {daemon.calibration_error}: shots are refused", flush=True)
        _serve(daemon, sock, verbose=logging.getLogger().level <= logging.INFO)
    finally:
        daemon.stop()
        sock.close()
    print("hairbooth daemon stopped", flush=True)
    return 0


def _serve(daemon: Any, sock: socket.socket, *, verbose: bool) -> None:
    import uvicorn

    from ui.web.server import create_web_app

    class Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: Any) -> None:
            daemon.events.close()  # end the event streams first, or the server waits for them
            super().handle_exit(sig, frame)
            # uvicorn re-raises the signal after serving; SIGTERM would then kill us before daemon.stop()
            # (devices left open, a running shot cut off): a signal is a request to stop cleanly instead
            self._captured_signals.clear()

    # proxy_headers off: uvicorn would take X-Forwarded-For from any local peer as the client's address; the app
    # reads it only from the configured api.trusted_proxies (capture.clients)
    config = uvicorn.Config(create_web_app(daemon, daemon.config), log_level="info" if verbose else "warning", lifespan="off",
                            timeout_graceful_shutdown=5, proxy_headers=False)
    Server(config).run(sockets=[sock])

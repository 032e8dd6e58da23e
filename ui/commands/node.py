"""``hairbooth node --config node.toml``: a capture node serving the cameras on this host's USB buses to the booth
daemon over the LAN (the API: :mod:`capture.node`; the file: :mod:`rig.config.node`).

The node opens its cameras, listens on ``node.host``:``node.port`` (HTTPS when ``node.tls_cert`` and
``node.tls_key`` are given) and serves until stopped (Ctrl-C, SIGTERM). ``--port`` overrides the file's port
(0: any free port); ``--ready-file`` writes ``{"url", "port", "pid"}`` there once it listens (what the mock
nodes of ``--nodes N`` wait for). ``hairbooth node --new-token`` prints a fresh token and the scrypt hash to
put in ``node.token_hash`` (the token goes to the rig config's ``[[node]]`` ``token_env`` / ``token_file``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import threading
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("node", help="run a capture node: this host's cameras served to the booth daemon",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", type=Path, help="node configuration (TOML)")
    src.add_argument("--new-token", action="store_true", help="print a new node token and its hash, and exit")
    p.add_argument("--port", type=int, help="listen port (default: the file's node.port; 0: any free port)")
    p.add_argument("--ready-file", type=Path, help="write the node's URL there (JSON) once it listens")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.new_token:
        from rig.secrets import hash_secret, new_token

        token = new_token()
        print(f"token:      {token}")
        print(f"token_hash: {hash_secret(token)}")
        return 0
    from capture.node import create_node_app
    from rig.config.node import load_node_config
    from ui.commands.daemon import _bind
    from ui.nodes import build_node

    cfg = load_node_config(args.config)
    host = cfg.node.host
    port = cfg.node.port if args.port is None else int(args.port)
    sock = _bind(host, port)
    port = sock.getsockname()[1]
    scheme = "https" if cfg.node.tls_cert else "http"
    url = f"{scheme}://{host if ':' not in host else f'[{host}]'}:{port}"
    try:
        node, hooks = build_node(cfg)
    except BaseException:
        sock.close()
        raise
    try:
        app = create_node_app(node, token_hash=cfg.node.token_hash, **hooks)
        threading.Thread(target=node.open_all, name="node-open", daemon=True).start()
        print(f"hairbooth node {cfg.node.name}: {url} ({len(node.cameras)} camera(s))", flush=True)
        if args.ready_file is not None:
            tmp = args.ready_file.with_name(args.ready_file.name + ".part")
            tmp.write_text(json.dumps({"url": url, "port": port, "pid": os.getpid()}), encoding="utf-8")
            tmp.replace(args.ready_file)
        _serve(app, sock, cfg, verbose=logging.getLogger().level <= logging.INFO)
    finally:
        node.close()
        sock.close()
    print(f"hairbooth node {cfg.node.name} stopped", flush=True)
    return 0


def _serve(app: Any, sock: socket.socket, cfg: Any, *, verbose: bool) -> None:
    import uvicorn

    class Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: Any) -> None:
            super().handle_exit(sig, frame)
            self._captured_signals.clear()  # a signal is a request to stop cleanly (cameras closed in run())

    tls: dict[str, Any] = {}
    if cfg.node.tls_cert is not None:
        tls = {"ssl_certfile": str(cfg.node.tls_cert), "ssl_keyfile": str(cfg.node.tls_key)}
    config = uvicorn.Config(app, log_level="info" if verbose else "warning", lifespan="off",
                            timeout_graceful_shutdown=3, proxy_headers=False, **tls)
    Server(config).run(sockets=[sock])

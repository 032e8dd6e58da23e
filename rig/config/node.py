"""The configuration of a capture node (``hairbooth node --config node.toml``): one TOML file.

Layout::

    [node]
    name = "node2"                      # as the rig config's [[node]] names it
    host = "0.0.0.0"                    # listen address
    port = 8765
    token_hash = "scrypt$16384$8$1$..." # rig.secrets.hash_secret(token); the daemon holds the token itself
    tls_cert = "certs/node2.pem"        # both or neither: HTTPS with this certificate and key
    tls_key = "certs/node2.key"
    spool_dir = "/var/lib/hairbooth/node2"   # where a frame waits between its download and its transfer

    [cameras]        # the rig config's section: backend, settings, max_downloads_per_bus, keepalive_s, replay
    [timeouts]       # camera_open_s, download_s are used
    [[camera]]       # the cameras on this host's USB buses, as in the rig config

Every problem of the file is reported at once (:class:`rig.errors.ConfigError`), each naming its key.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, ValidationError, model_validator

from rig.config.model import (
    _NODE_NAME_RE,
    CameraEntry,
    CamerasConfig,
    PathValue,
    Section,
    TimeoutsConfig,
    Word,
    rig_problems,
)
from rig.config.problems import problem_lines
from rig.config.reading import MAX_NESTING, _read_text, nested_deeper_than
from rig.config.validators import Integer, SecretHash, Text, raise_problems
from rig.errors import ConfigError

__all__ = ["NodeConfig", "NodeSection", "load_node_config", "parse_node_config"]


class NodeSection(Section):
    """``[node]``: who the node is, where it listens, how it is reached."""

    name: Annotated[str, Text(pattern=_NODE_NAME_RE, what="1-32 letters, digits, '_' or '-' (starting alphanumeric)")]
    """The node's name (the rig config's ``[[node]] name``)."""
    host: Word = "127.0.0.1"
    """The listen address (``0.0.0.0``: every interface of the booth's LAN)."""
    port: Annotated[int, Integer(0, 65535)] = 8765
    """The listen port (0: any free one, printed at start)."""
    token_hash: Annotated[str, SecretHash()]
    """The scrypt hash of the node's token (``hairbooth rig hash-secret``); the daemon sends the token itself."""
    tls_cert: PathValue | None = None
    """The certificate (PEM) of HTTPS; with ``tls_key``."""
    tls_key: PathValue | None = None
    """The private key (PEM) of ``tls_cert``."""
    spool_dir: PathValue
    """Where a downloaded frame waits (on disk) until the daemon has fetched it; emptied at start."""
    replay_cards_dir: PathValue | None = None
    """Replay cameras only: their cards are kept in this folder, so a node killed and started again finds the
    frames still on them (as a real body's card outlives the node); None: in memory."""

    @model_validator(mode="after")
    def _tls_pair(self) -> NodeSection:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise_problems("node", [(("tls_key" if self.tls_key is None else "tls_cert",),
                                     "give both tls_cert and tls_key (HTTPS) or neither")])
        return self


class NodeConfig(Section):
    """A whole node file (module docstring)."""

    node: NodeSection
    cameras: CamerasConfig = Field(default_factory=CamerasConfig)
    timeouts: TimeoutsConfig = Field(default_factory=TimeoutsConfig)
    camera: tuple[CameraEntry, ...] = ()
    source: str = "<string>"

    @model_validator(mode="after")
    def _cameras_agree(self) -> NodeConfig:
        raise_problems("NodeConfig", rig_problems(self.camera, None))
        return self


def parse_node_config(text: str, *, source: str = "<string>", base_dir: Path | None = None) -> NodeConfig:
    """Parse and validate node-config TOML ``text``; relative paths against ``base_dir``."""
    try:
        doc: Any = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(source, [f"invalid TOML: {e}"]) from None
    except RecursionError:
        raise ConfigError(source, [f"nested deeper than {MAX_NESTING} levels"]) from None
    if nested_deeper_than(doc, MAX_NESTING):
        raise ConfigError(source, [f"nested deeper than {MAX_NESTING} levels"])
    if isinstance(doc.get("cameras"), dict) and doc["cameras"].get("backend") == "replay" and "replay" not in doc["cameras"]:
        doc["cameras"] = {**doc["cameras"], "replay": {}}
    try:
        return NodeConfig.model_validate({**doc, "source": source}, context={"base_dir": base_dir})
    except ValidationError as e:
        raise ConfigError(source, problem_lines(e, NodeConfig)) from None


def load_node_config(path: str | Path) -> NodeConfig:
    """Read the node configuration file ``path`` (relative paths inside it against its folder)."""
    p = Path(path)
    return parse_node_config(_read_text(p), source=str(p), base_dir=p.resolve().parent)


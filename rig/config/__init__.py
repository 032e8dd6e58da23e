"""The rig configuration: one TOML file read into frozen pydantic models, validated strictly.

- :mod:`rig.config.model`: the models (one per TOML section) and the checks across sections;
- :mod:`rig.config.validators`: the field types (ranges, choices, paths, channel maps) and their messages;
- :mod:`rig.config.problems`: pydantic's errors as one ``key.path: problem`` line each;
- :mod:`rig.config.reading`: the file layout, :func:`parse_rig_config`, :func:`load_rig_config`,
  :func:`check_rig_config`;
- :mod:`rig.config.errors`: the errors of a configured rig's lookups and trigger arguments.

Every problem of a file, or of a config built in code, is raised at once as one :class:`rig.errors.ConfigError`.
"""

from rig.config.errors import TriggerArgumentError, UnknownCameraError, UnknownChannelError
from rig.config.model import (
    TRIGGER_BACKENDS,
    ApiConfig,
    CameraEntry,
    CamerasConfig,
    Ch340RelayConfig,
    EsperConfig,
    FeedbackConfig,
    GpiodConfig,
    NodeEntry,
    PipelineConfig,
    ReplayConfig,
    RigConfig,
    TimeoutsConfig,
    TriggerConfig,
    UsbRelayConfig,
)
from rig.config.reading import check_rig_config, load_rig_config, parse_rig_config

__all__ = [
    "TRIGGER_BACKENDS",
    "ApiConfig",
    "CameraEntry",
    "CamerasConfig",
    "Ch340RelayConfig",
    "EsperConfig",
    "FeedbackConfig",
    "GpiodConfig",
    "NodeEntry",
    "PipelineConfig",
    "ReplayConfig",
    "RigConfig",
    "TimeoutsConfig",
    "TriggerArgumentError",
    "TriggerConfig",
    "UnknownCameraError",
    "UnknownChannelError",
    "UsbRelayConfig",
    "check_rig_config",
    "load_rig_config",
    "parse_rig_config",
]

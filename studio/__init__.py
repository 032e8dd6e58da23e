"""The synthetic studio: a subject with known hair, and what cameras or stereo would see of it — the
ground truth behind ``hairbooth synth``, the demo and every benchmark. It may use ``hairfit`` and ``recon``,
never ``capture``, ``ui``, ``rig`` or the device simulators (import-linter enforces it).

* :mod:`studio.head`: the head-and-shoulders implicit, its mesh and its scalp.
* :mod:`studio.styles`: procedural ground-truth hairstyles (``generate_style``) and a PNG preview.
* :mod:`studio.cloud_sampler`: oriented clouds of the visible hair with noise and outliers.
* :mod:`studio.rig`, :mod:`studio.render`, :mod:`studio.shoot`, :mod:`studio.calib_target`: the virtual
  66-camera rig, its renderer, a recorded shoot of the subject, and a calibration-target shoot.
"""

from studio.cloud_sampler import CloudSample, CloudSamplerConfig, sample_cloud
from studio.head import Head, HeadConfig, default_head
from studio.styles import STYLES, StyleSpec, describe_styles, generate_style, preview_style_png, style_names

__all__ = [
    "STYLES",
    "CloudSample",
    "CloudSamplerConfig",
    "Head",
    "HeadConfig",
    "StyleSpec",
    "default_head",
    "describe_styles",
    "generate_style",
    "preview_style_png",
    "sample_cloud",
    "style_names",
]

"""The synthetic studio: a subject with known hair, and what cameras or stereo would see of it.

* :mod:`studio.head`: the head-and-shoulders implicit, its mesh and its scalp.
* :mod:`studio.styles`: procedural ground-truth hairstyles (``generate_style``) and a PNG preview.
* :mod:`studio.cloud_sampler`: oriented clouds of the visible hair with noise and outliers.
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

"""hairfit: strand model, example-strand simulation, fitting, synthesis and hair file formats.

Units and frame: millimetres; +y up (gravity -y); origin at the head centre; +z toward the face.
"""

from hairfit.errors import HairfitError, HairFormatError, ParameterError, StrandError
from hairfit.strands import StrandSet

__all__ = ["HairFormatError", "HairfitError", "ParameterError", "StrandError", "StrandSet"]

"""VCPP: 3-D volume coverage path planning for robotic ICH evacuation.

The package is importable without Slicer or Qt. Coordinates in the API are RAS
millimetres, angles radians; arrays are indexed ``[i, j, k]``.
"""

from .errors import VCPPError

__version__ = "0.1.0"
__all__ = ["VCPPError", "__version__"]

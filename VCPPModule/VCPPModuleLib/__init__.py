"""Helpers of the VCPP Slicer module (Slicer loads every ``.py`` beside ``VCPPModule.py`` as a
module, so they live in this package): :mod:`.mrml` converts MRML nodes to the Logic's plain
types (numpy arrays, 4x4 matrices, dataclasses) and back."""

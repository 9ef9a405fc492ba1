"""matplotlib for every figure the package draws: the file-only ``Agg``
backend in scripts and the CLI, and whatever backend a Jupyter kernel has
chosen (``%matplotlib inline``) when run from a notebook, so that drawing
a file never turns a notebook's inline figures off."""

from __future__ import annotations

import sys


def pyplot():
    """``matplotlib.pyplot``, the backend set as the module doc says."""
    import matplotlib

    if "ipykernel" not in sys.modules:  # files only, unless a notebook shows them inline
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt

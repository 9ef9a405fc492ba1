"""simsched: a discrete-event simulator of the two-level scheduler of
Hermann, Raffin, Faure, Gautier and Allard, "Multi-GPU and Multi-CPU
Parallelization for Interactive Physics Simulations" (Euro-Par 2010).

The package is a pipeline; each folder is one stage and imports only from
earlier ones:

    physics/   real FEM / mass-spring / contact kernels and the scenes
    workload/  physics runs -> workload traces -> per-step task graphs
    costs/     task work -> seconds on a CPU core or a GPU
    machine/   hardware profiles: processing units, memory nodes, PCIe
    runtime/   SimPy execution of a task graph on a modelled machine
    policies/  partition mapping and work-stealing policies
    experiments/  the paper's experiments, figures and report
"""

__version__ = "0.1.0"

import os as _os
from pathlib import Path as _Path


def _numba_cache_outside_site_packages(here: _Path | None = None) -> None:
    """numba caches compiled kernels beside their source by default.  For an
    installed copy that is inside site-packages, where pip's install record
    does not list them: an uninstall leaves the folder behind, and a later
    editable install of the same environment is shadowed by it (an empty
    namespace package).  An installed copy caches in the user's cache
    folder instead; a checkout keeps numba's default.  (Set before any
    module imports numba; a NUMBA_CACHE_DIR the user set wins.)"""
    here = here or _Path(__file__).resolve().parent
    if "NUMBA_CACHE_DIR" in _os.environ or not {"site-packages", "dist-packages"} & set(
            here.parts):
        return
    try:
        base = _Path(_os.environ.get("XDG_CACHE_HOME") or _Path.home() / ".cache")
    except RuntimeError:  # no home folder: numba's default stands
        return
    _os.environ["NUMBA_CACHE_DIR"] = str(base / "simsched" / "numba")


_numba_cache_outside_site_packages()


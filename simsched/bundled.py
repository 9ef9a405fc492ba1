"""Where the bundled ``models/`` and ``scenarios/`` folders are.

A checkout has them at its top level; a wheel installs them as data files
under ``<prefix>/share/simsched/`` (``pyproject.toml``; ``~/.local/share``
for a ``--user`` install), so an installed simsched finds its profiles and
scenes from any working directory.
"""

from __future__ import annotations

import os
import sys
import sysconfig
from pathlib import Path


def bundled_dir(name: str) -> Path:
    """The first of these that exists (else the last): the checkout the
    package was imported from (an editable install, or running from the
    checkout: the folder above it holds ``pyproject.toml``); the data files
    of this environment's install, then of a ``--user`` install; last
    ``./<name>``.  A ``models/`` or ``scenarios/`` folder of the user's own in
    the working directory never hides the bundled ones."""
    candidates = []
    top = Path(__file__).resolve().parents[1]
    if (top / "pyproject.toml").is_file():
        candidates.append(top / name)
    prefixes = [sysconfig.get_paths()["data"], sys.prefix, sys.base_prefix]
    try:
        prefixes.append(sysconfig.get_paths(f"{os.name}_user")["data"])
    except KeyError:  # no user scheme on this platform
        pass
    candidates += [Path(p) / "share" / "simsched" / name for p in dict.fromkeys(prefixes)]
    candidates.append(Path.cwd() / name)
    return next((c for c in candidates if c.is_dir()), candidates[-1])


def named(name: str | Path, *folders: Path) -> Path:
    """``name`` as a path; or, where no such file is and ``name`` is a bare
    name (``falling-objects``), ``<folder>/<name>.toml`` of the first of
    ``folders`` that has it (a bundled scenario or profile by its name)."""
    path = Path(name)
    if path.exists() or path.suffix or len(path.parts) != 1:
        return path
    return next((f / f"{name}.toml" for f in folders if (f / f"{name}.toml").is_file()), path)

"""``simsched list scenarios|machines|policies``."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="list the scenarios, machine profiles or policies",
                       description="List what can be named on the command line.")
    p.add_argument("what", choices=("scenarios", "machines", "policies"))
    p.set_defaults(func=run)


def scenarios_dir() -> Path:
    """The bundled scenarios (:func:`simsched.bundled.bundled_dir`)."""
    from simsched.bundled import bundled_dir

    return bundled_dir("scenarios")


def rows(what: str) -> list[tuple[str, str]]:
    """(name, one-line description) of each item."""
    if what == "policies":
        from simsched.policies import POLICIES

        out = []
        for name, cls in sorted(POLICIES.items()):
            doc = (cls.__doc__ or "").strip().splitlines()
            opts = ", ".join(f"{k}={v!r}" for k, v in cls.options.items())
            out.append((name, (doc[0] if doc else "") + (f" [options: {opts}]" if opts else "")))
        return out
    if what == "machines":
        from simsched.machine.profile import list_profiles, models_dir

        folder = models_dir()
        return [(name, _description(folder / f"{name}.toml")) for name in list_profiles()]
    folder = scenarios_dir()
    return [(_short(path), _description(path)) for path in sorted(folder.glob("*.toml"))]


def _short(path: Path) -> str:
    """The path as a user would type it: relative to the current folder when inside it."""
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _description(path: Path) -> str:
    try:
        return str(tomllib.loads(path.read_text(encoding="utf-8")).get("description", ""))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return "(unreadable: simsched validate it)"


def run(args: argparse.Namespace) -> int:
    items = rows(args.what)
    if not items:
        print(f"no {args.what} found")
        return 0
    width = max(len(n) for n, _ in items)
    for name, text in items:
        print(f"{name:<{width}}  {text}")
    return 0

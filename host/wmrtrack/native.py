"""The host-only C extensions (bindings/build_host.py), loaded and checked against their
sources: in a source tree an extension built from other sources is refused by name, with
the command that rebuilds it (an installed package has no sources to compare with)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HINT = "run `make setup` (or `pip install -e .` at the repository root) to build it"


def load_extension(name: str, what: str, error: type[Exception]):
    """wmrtrack._NAME ("plant", "hil"), or ``error`` saying it is missing or stale."""
    try:
        mod = importlib.import_module(f"wmrtrack._{name}")
    except ImportError as exc:
        raise error(f"{what} wmrtrack._{name} is not built ({exc}); {HINT}") from None
    build = REPO / "bindings" / "build_host.py"
    if build.exists():
        sys.path.insert(0, str(build.parent))
        try:
            import build_host
        finally:
            sys.path.pop(0)
        ext = build_host.EXTENSIONS[name]
        if mod.ffi.string(getattr(mod.lib, ext.hash_function)()).decode() != ext.source_hash():
            raise error(f"{what} {mod.__file__} is stale; {HINT}")
    return mod

"""Where the repository's files are, found from this file (the tests run from any folder)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"


def config_file(name: str) -> Path:
    """The bundled scenario ``name`` (``configs/<name>.yaml``)."""
    return CONFIGS / f"{name}.yaml"

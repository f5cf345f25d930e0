"""Where the repository's files are, found from this file (the tests run from any folder)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"


def config_file(name: str) -> Path:
    """The bundled scenario ``name`` (``configs/<name>.yaml``)."""
    return CONFIGS / f"{name}.yaml"


def shared_folder() -> Path:
    """The machine's ``shared/`` folder (paper, PX4 reference, tools): the first beside the repository
    or beside one of its parent folders (a clone in ``work/main`` and a worktree in ``work/wt/x``
    both find ``work/shared``); ``REPO.parent / "shared"`` when there is none."""
    return next((folder / "shared" for folder in REPO.parents if (folder / "shared").is_dir()), REPO.parent / "shared")

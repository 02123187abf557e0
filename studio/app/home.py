"""Where the app keeps its own things: one function, so that the path checks (safe.py) and the actions agree on it
without importing each other."""

from __future__ import annotations

import os
from pathlib import Path


def studio_home() -> Path:
    """Where the app keeps its own things (the scratch project): $STUDIO_HOME, else the XDG data folder."""
    env = os.environ.get("STUDIO_HOME")
    if env:
        return Path(env)
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "state-studio"

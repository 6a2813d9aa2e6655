"""What every benchmark writes with its figures: the machine, and the result file itself."""

from __future__ import annotations

import json
import os
import platform
import sys
from typing import Any


def machine() -> dict[str, Any]:
    """The machine a figure was measured on."""
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "python": sys.version.split()[0]}


def save(path: str | None, result: dict[str, Any]) -> None:
    """Write ``result`` as JSON to ``path`` (creating its directory); nothing when ``path`` is None."""
    if not path:
        return
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump(result, f, indent=1)

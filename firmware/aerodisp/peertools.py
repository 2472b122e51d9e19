"""Where the real peers are (ArduCopter SITL, the official `mcap` CLI): `../shared/tools` beside
the checkout, or beside the checkout this one was cloned from (a fresh clone in a temporary
directory still finds them); AERODISP_TOOLS_DIR overrides both. A leaf: imports nothing of ours."""

from __future__ import annotations

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def tools_dir(root: Path = ROOT) -> Path:
    """The first of AERODISP_TOOLS_DIR, root/../shared/tools and origin/../shared/tools that exists
    (the second when none does: the place the error messages name)."""
    env = os.environ.get("AERODISP_TOOLS_DIR")
    if env:
        return Path(env)
    beside = root.parent / "shared" / "tools"
    origin = _origin_checkout(root)
    for cand in (beside, origin.parent / "shared" / "tools" if origin else None):
        if cand is not None and cand.is_dir():
            return cand
    return beside


def _origin_checkout(root: Path) -> Path | None:
    """The local checkout `origin` points at (a clone of a path), None for a URL or no git."""
    try:
        text = (root / ".git" / "config").read_text()
    except OSError:
        return None
    m = re.search(r'\[remote "origin"\][^\[]*?^\s*url\s*=\s*(\S+)', text, re.M)
    if m is None or "://" in m.group(1) or ":" in m.group(1).split("/")[0]:
        return None
    path = Path(m.group(1)).expanduser()
    return path if path.is_absolute() else (root / path).resolve()

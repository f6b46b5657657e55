"""Output folders: every ``--out`` is checked for writability before any compute."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from mjx_quadarm.core.errors import SpecError


def check_writable(out: str | Path, what: str = "out") -> Path:
    """``out`` as a folder this process can write, created if missing; else ``SpecError`` naming ``what``
    (before any compute: an existing file, a path under a file, a read-only filesystem)."""
    out = Path(out)
    for parent in [out, *out.parents]:
        if parent.exists() and not parent.is_dir():
            raise SpecError(f"{what}: {parent} is a file, not a folder; choose another --{what}")
        if parent.exists():
            break
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f"_write-test.{socket.gethostname()}.{os.getpid()}.tmp"  # hosts may share the folder
        probe.write_text("")
        # missing_ok: another process of a multi-process run, starting on the same folder, may have
        # removed it already with the stale temporaries (the write is what this checks)
        probe.unlink(missing_ok=True)
    except OSError as e:
        raise SpecError(f"{what}: {out} is not writable ({e.strerror or type(e).__name__})") from None
    return out

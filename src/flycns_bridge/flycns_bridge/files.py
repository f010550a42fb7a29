"""Writing result files so that a crash or a reader never sees half a file."""
from __future__ import annotations

import os
import pathlib
from typing import BinaryIO, Callable


def atomic_write(path: str | pathlib.Path, write: Callable[[BinaryIO], object], mode: int | None = None) -> None:
    """Write through `write(f)` into a temporary sibling, then rename it over `path`; with `mode`
    the file has those permissions before its first byte (a secret is never readable by others)."""
    target = pathlib.Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp")
    with open(tmp, "wb") as f:
        if mode is not None:
            os.fchmod(f.fileno(), mode)
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, target)

"""Files written whole or not at all.

A run can be killed at any instruction, and what it left in its folder is read back when it
resumes (exploration data, ``perception.pt``, ``policy.pt``, a fit's key, a reproduce seed's
state). :func:`written_whole` gives the writer a temporary path beside the target and moves it
into place (``os.replace``, atomic on one filesystem) only when the writing ended cleanly, so a
reader finds the old file or the new one, never half of one.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def written_whole(path: str | Path) -> Iterator[Path]:
    """Write to the yielded temporary path (``<name>.part``, beside ``path``; folders made); it
    becomes ``path`` when the block ends, and is removed if the block raises."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".part")
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, p)


def write_text_whole(path: str | Path, text: str) -> Path:
    """``Path.write_text``, written whole (:func:`written_whole`)."""
    with written_whole(path) as tmp:
        tmp.write_text(text)
    return Path(path)

"""Files that appear whole or not at all.

:func:`atomic_output` yields a temporary path beside the target; when the
block ends without an exception the file gets the permissions a plain
``open(path, "w")`` would give (``0o666`` less the umask: ``mkstemp`` creates
``0o600``) and is renamed onto the target (atomic on POSIX within one
filesystem); otherwise it is removed. A reader never sees a half-written
file, and an interrupted write leaves nothing behind.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_output", "write_text_atomic"]


@contextmanager
def atomic_output(path):
    """``with atomic_output(path) as tmp:`` write ``tmp`` (a ``str``, same
    folder and suffix as ``path``); it becomes ``path`` when the block ends."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=p.suffix, dir=str(p.parent))
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` so that it appears complete or not at all."""
    p = Path(path)
    with atomic_output(p) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    return p

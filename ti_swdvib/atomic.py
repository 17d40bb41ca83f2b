"""Atomic file replacement, shared by every writer: readers never see a partial file."""
import contextlib
import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def publish(tmp, path):
    """Move a finished temporary file into place, readable as the umask allows (mkstemp
    makes 0600; results are for sharing)."""
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)


@contextlib.contextmanager
def replacing(path, suffix=None):
    """Yield a temporary path in the folder of ``path``; when the block ends without an
    exception, move it into place (os.replace), else remove it.

    ``suffix`` (default: that of ``path``) lets format-sniffing writers see the extension.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.",
                               suffix=path.suffix if suffix is None else suffix)
    os.close(fd)
    try:
        yield tmp
        publish(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)

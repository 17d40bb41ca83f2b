"""Atomic file replacement, shared by every writer of the package: readers never see a
partial file. (A bottom-layer module: the mesh writer uses it as well as the outputs.)"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temp_path(path, suffix=None) -> str:
    """A new, empty, hidden temporary file (``.<stem>.*<suffix>``) in the folder of
    ``path`` (created if missing), to be moved into place by :func:`publish`. ``suffix``
    (default: that of ``path``) lets format-sniffing writers see the extension."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.",
                               suffix=path.suffix if suffix is None else suffix)
    os.close(fd)
    return tmp


def publish(tmp, path):
    """Move the finished temporary file ``tmp`` into place at ``path`` (os.replace),
    readable as the umask allows (mkstemp makes 0600; results are for sharing)."""
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_path(path, suffix=None):
    """Yield a temporary path in the folder of ``path`` (:func:`temp_path`); when the
    block ends without an exception, move it into place (:func:`publish`), else remove
    it. Readers never see a partial file. The one way the package replaces a file::

        with atomic_path("out/mesh.vtu") as tmp:
            meshio.write(tmp, mesh)

    A writer whose file outlives one block (a movie: frames added, then closed) takes
    ``temp_path`` when it starts and calls ``publish`` when it finishes.
    """
    tmp = temp_path(path, suffix)
    try:
        yield tmp
        publish(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def atomic_write(path, write, mode="w", newline=None):
    """Call ``write(file)`` on a temporary file opened with ``mode`` (and ``newline``, for
    text: "" for the csv module), flushed to disk before it is moved into place (see
    atomic_path); returns the Path."""
    path = Path(path)
    with atomic_path(path, suffix=".tmp") as tmp:
        with open(tmp, mode, **({} if "b" in mode else {"newline": newline})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_text_atomic(path, text: str):
    """``text`` into ``path``, atomically; returns the Path."""
    return atomic_write(path, lambda f: f.write(text))


def write_image(path, img):
    """An (H, W, 3) uint8 image into ``path`` (format from the suffix, PNG by default),
    atomically; returns the Path."""
    import imageio.v2 as imageio
    path = Path(path)
    with atomic_path(path, suffix=path.suffix or ".png") as tmp:
        imageio.imwrite(tmp, img)
    return path

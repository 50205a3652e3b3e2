"""Scratch folders in the temporary folder that outlive no process for long: each is owned by
the process that made it through an flock on its ``owner.lock``, which the kernel releases when
that process ends, however (SIGKILL, out of memory: no clean-up of its own runs). The next
scratch folder made on the machine removes the folders of owners that are gone.

A campaign run flies in one (quadftc.campaign.runner.fly_run), a warm pair keeps its vehicle's
tlog in one (quadftc.campaign.warm).
"""

from __future__ import annotations

import fcntl
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

PREFIX = "quadftc-scratch-"  #: every scratch folder's name starts so
OWNER_FILE = "owner.lock"  #: in a scratch folder: locked (flock) while its owner lives


class ScratchFolder:
    """A folder ``PREFIX + label + random`` in ``root`` (the temporary folder), owned by this
    process until :meth:`remove`."""

    def __init__(self, label: str, root: Path | None = None):
        remove_abandoned(root)
        self.path = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{label}-", dir=root))
        # locked before it gets its name, so that nobody finds it unlocked
        fd, staged = tempfile.mkstemp(dir=self.path, prefix=".owner-")
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.replace(staged, self.path / OWNER_FILE)
        self.owner = fd

    def remove(self) -> None:
        """Remove the folder and all in it."""
        shutil.rmtree(self.path, ignore_errors=True)
        os.close(self.owner)


@contextmanager
def scratch_folder(label: str):
    """A ScratchFolder's path for the ``with`` block, removed after it."""
    folder = ScratchFolder(label)
    try:
        yield folder.path
    finally:
        folder.remove()


def remove_abandoned(root: Path | None = None) -> list[Path]:
    """Remove the scratch folders in ``root`` (the temporary folder) whose owner is gone: their
    OWNER_FILE is no longer locked. Folders without one are left alone. Returns those removed."""
    removed = []
    for folder in Path(root or tempfile.gettempdir()).glob(PREFIX + "*"):
        try:
            fd = os.open(folder / OWNER_FILE, os.O_RDWR)
        except OSError:  # being made, another user's, or removed meanwhile
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # BlockingIOError: its owner lives
            continue
        else:
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
        finally:
            os.close(fd)
    return removed

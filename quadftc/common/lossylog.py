"""What a log does when its disk fails (full, gone, hung): it never stops the process that
writes it. The first failure is said once on stderr; from then on the log drops what it is given
and counts it, so that memory stays bounded and the process's stats line can say what was lost.
sim-vehicle's tlog (quadftc.common.mavlink.tlog) and truth log (sim_vehicle.truth_log) share it.
"""

from __future__ import annotations

import sys


class LossyLog:
    """The failure bookkeeping of one log file: ``dropped`` counts the records (frames, rows)
    lost, ``failed`` says why the log stopped ('' while it writes). ``kind`` names the log in
    the warning ('tlog', 'truth log')."""

    def __init__(self, kind: str, path):
        self.kind, self.path = kind, path
        self.dropped = 0  #: records lost: to a failed or hung write, and every record given after it
        self.failed = ""  #: why the log stopped ('' while it writes): the first error of the disk

    def fail(self, why) -> None:
        """The disk failed (``why``: an OSError or a text): the log stops; said once, on stderr."""
        if not self.failed:
            text = (why.strerror or str(why)) if isinstance(why, OSError) else why
            self.failed = f"{self.path}: {text}"
            print(f"{self.kind}: cannot write {self.failed}; the log stops here, what follows is dropped",
                  file=sys.stderr, flush=True)

    def close_file(self, fh) -> None:
        """Close ``fh`` (flushing what it buffers) without raising: a failure goes to :meth:`fail`
        (the file is closed all the same)."""
        try:
            fh.close()
        except OSError as exc:
            self.fail(exc)

"""Processes that stop cleanly on a signal and do not outlive the process that started them.

- :func:`raise_on_termination`: SIGTERM and SIGHUP raise :class:`Terminated` (a
  KeyboardInterrupt) in the main thread, so whatever handles Ctrl-C (write what was flown, stop
  the children) handles them too. The exit status is then 128 + the signal number (143 for SIGTERM).
- :func:`child_env` and :func:`die_with_parent`: a process that quadftc starts (sim-vehicle,
  ``quadftc fly``, a campaign worker) learns its parent's pid from the environment and asks the
  Linux kernel for a SIGTERM when its parent dies (``PR_SET_PDEATHSIG``, through ctypes); where
  that is not available, a thread notices that its parent pid changed. Either way it then stops
  as on any SIGTERM: even a parent killed with SIGKILL leaves no process behind.

``PR_SET_PDEATHSIG`` fires when the *thread* that started the child exits, not the process:
start children from a thread that lives as long as they should (the main thread; a pool's
worker thread for the length of the task that waits for them).
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import os
import signal
import sys
import threading
import time

PARENT_PID = "QUADFTC_PARENT_PID"  #: environment variable: the pid a child must not outlive
PR_SET_PDEATHSIG = 1  #: prctl option (linux/prctl.h)
PARENT_POLL = 0.5  #: s between two looks at the parent pid, where the kernel cannot watch it


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised like Ctrl-C's KeyboardInterrupt."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def _raise_terminated(signum, frame):
    raise Terminated(signum)


def raise_on_termination() -> None:
    """From now on SIGTERM and SIGHUP raise :class:`Terminated` in the main thread (called from
    another thread, as when a command runs inside a test's worker thread: nothing)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, _raise_terminated)


@contextlib.contextmanager
def on_termination(stop):
    """Within the block, SIGTERM and SIGHUP call ``stop()`` instead of raising, and
    :class:`Terminated` is raised when the block ends. For code that must wind down by itself: a
    Textual app interrupted by an exception leaves its driver threads running, and the process
    never exits; ``app.exit`` ends it cleanly (run on the app's event loop, woken up for it)."""
    received = []

    def handler(signum, frame):
        received.append(signum)
        try:
            asyncio.get_running_loop().call_soon_threadsafe(stop)
        except RuntimeError:  # no event loop in this thread
            stop()

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.signal(signum, handler) for signum in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)
    if received:
        raise Terminated(received[0])


def exit_status(interrupt: KeyboardInterrupt) -> int:
    """The exit status for an interrupt: 128 + its signal (130 for Ctrl-C)."""
    return interrupt.exit_status if isinstance(interrupt, Terminated) else 128 + signal.SIGINT


def child_env(env=None) -> dict[str, str]:
    """The environment for a child that must die with this process (see :func:`die_with_parent`)."""
    env = dict(os.environ if env is None else env)
    env[PARENT_PID] = str(os.getpid())
    return env


def die_with_parent(parent: int | None = None) -> None:
    """Receive SIGTERM when ``parent`` dies (default: the pid in ``QUADFTC_PARENT_PID``, removed
    from the environment so that this process's own children do not inherit it; nothing if unset)."""
    if parent is None:
        text = os.environ.pop(PARENT_PID, "")
        if not text.isdigit():
            return
        parent = int(text)
    if not _kernel_watches_parent():
        threading.Thread(target=watch_parent, args=(parent,), name="watch-parent", daemon=True).start()
    if os.getppid() != parent:  # it died before we could ask
        os.kill(os.getpid(), signal.SIGTERM)


def watch_parent(parent: int, poll: float = PARENT_POLL) -> None:
    """The portable fallback: send ourselves SIGTERM once our parent is no longer ``parent``."""
    while os.getppid() == parent:
        time.sleep(poll)
    os.kill(os.getpid(), signal.SIGTERM)


def _kernel_watches_parent() -> bool:
    """Ask Linux for SIGTERM at the parent's death; False where that is not possible."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False

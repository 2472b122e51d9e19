"""A child that must not outlive the process that started it (the simulated autopilot under
`aerodisp run`, SITL under `aerodisp sim ardupilot`): a SIGKILL of the parent runs none of its
cleanup, so the child asks the kernel.

PR_SET_PDEATHSIG delivers a signal when the parent thread that forked the child ends. It is set in
the child at its start, after which a parent that already died (the child was then reparented) is
checked once, by comparing getppid() with the pid the parent passed down: no window is left.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def exit_with_parent(parent_pid: int, sig: int = signal.SIGTERM) -> bool:
    """Ask for `sig` when the parent dies; exit now if it is already gone. False where the kernel
    has no prctl (not Linux): then only the parent's own shutdown stops the child."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        return False
    if os.getppid() != parent_pid:
        print(f"parent process {parent_pid} is gone: exiting", file=sys.stderr)
        raise SystemExit(0)
    return True


def die_with_parent(sig: int = signal.SIGKILL):
    """A `preexec_fn` for subprocess.Popen of a program we did not write (SITL): the same request,
    made in the forked child before it execs (the setting survives exec). libc is looked up here, in
    the parent: the child only makes the one call."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
    parent = os.getpid()

    def _in_child() -> None:
        prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:
            os._exit(0)

    return _in_child

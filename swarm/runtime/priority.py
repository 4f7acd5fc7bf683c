"""Lowering the CPU priority of a process that nobody waits for (the recorder, the plot workers),
and setting it back once the run's end waits for it.

On Linux with autogroups on (``/proc/sys/kernel/sched_autogroup_enabled``, the default of most
desktop and many server kernels), the scheduler first shares the CPU between sessions, equally,
and a thread's nice value counts only against the threads of its own session (sched(7), "The
autogroup feature"). Every process of a run is started in a session of its own, so ``os.nice``
alone leaves it an equal share against each vehicle. What does lower it is the nice value of its
session's autogroup, ``/proc/self/autogroup``, which a process may raise for itself.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

AUTOGROUP = Path("/proc/self/autogroup")
AUTOGROUP_ATTEMPTS = 20
AUTOGROUP_RETRY_S = 0.05


def yield_cpu(niceness: int, own_session: bool = False) -> bool:
    """Run this process (the calling thread and the threads it starts from now on) at
    ``niceness``, and, if it leads its session, that session's autogroup too. ``own_session``:
    first leave the parent's session (a process started inside another's, e.g. by
    multiprocessing), so that it leads one. Returns whether the autogroup's priority was set;
    in a session led by another process, or where there are no autogroups or it is not
    allowed, the nice value alone is set (or nothing)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, max(niceness, os.getpriority(os.PRIO_PROCESS, 0)))
    except (AttributeError, OSError):  # no priorities on this platform, or not allowed: run as is
        return False
    if own_session:
        try:
            os.setsid()
        except (AttributeError, OSError):  # already a session leader, or not allowed
            pass
    if os.getsid(0) != os.getpid():
        # In a session another process leads (a shell's, the launcher's): its autogroup is
        # that whole session's, not ours to lower.
        return False
    return _set_autogroup(niceness)


def restore_cpu() -> bool:
    """Back to the normal priority, for a process whose work has come onto the run's critical
    path (the recorder after the stop tick, a plot worker handed the figures): at the lower one
    it would wait for any other load of the machine, and the command's end with it (the paper
    mission's end took 20 s instead of 4 beside two busy processes of another session). Only the
    session's autogroup is set back to 0, which any process may do for its own: the thread's nice
    value cannot be lowered again without privileges, and in a session of its own it counts only
    against the session's other threads. Returns whether it was set back (False: not a session
    leader, no autogroups, or not allowed)."""
    if os.getsid(0) != os.getpid():
        return False
    return _set_autogroup(0)


def _set_autogroup(niceness: int) -> bool:
    """Write this session's autogroup nice value. Without CAP_SYS_ADMIN the kernel takes one such
    change every 100 ms, machine-wide, and refuses the others with EAGAIN (a run's recorder and
    plot workers lower theirs within milliseconds of each other): those are tried again."""
    for _ in range(AUTOGROUP_ATTEMPTS):
        try:
            AUTOGROUP.write_text(f"{niceness}\n", encoding="ascii")
            return True
        except BlockingIOError:  # EAGAIN: another change within the last 100 ms
            time.sleep(AUTOGROUP_RETRY_S)
        except OSError:  # no autogroups (or another kernel), or not allowed
            return False
    return False

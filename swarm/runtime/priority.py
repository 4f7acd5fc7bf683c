"""Lowering the CPU priority of a process that nobody waits for (the recorder, the plot workers).

On Linux with autogroups on (``/proc/sys/kernel/sched_autogroup_enabled``, the default of most
desktop and many server kernels), the scheduler first shares the CPU between sessions, equally,
and a thread's nice value counts only against the threads of its own session (sched(7), "The
autogroup feature"). Every process of a run is started in a session of its own, so ``os.nice``
alone leaves it an equal share against each vehicle. What does lower it is the nice value of its
session's autogroup, ``/proc/self/autogroup``, which a process may raise for itself.
"""

from __future__ import annotations

import os
from pathlib import Path

AUTOGROUP = Path("/proc/self/autogroup")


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
    try:
        AUTOGROUP.write_text(f"{niceness}\n", encoding="ascii")
    except OSError:  # no autogroups (or another kernel), or not allowed
        return False
    return True

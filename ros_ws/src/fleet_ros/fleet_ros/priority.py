"""The scheduling priority of a control-loop process (free-running mode: ``timing.nice``).

Why: the paper example's law at T = 10 ms diverges once its loop delay (from
a plant's sample to the tau computed from it acting on the plant) reaches
about 40 ms, and fastest in the first second, while the initial errors make
tau a thousand newtons (docs/free_running.md, "Priority of the loop"). With
one process per node a sample crosses three processes before its tau acts;
beside other work at the same priority (a busy core, other programs of the
boat's computer) each of them waits its turn for the CPU, and on a loaded
2-core machine the loop's processes got a third to a half of their ticks in
the first second and diverged at 0.4-0.6 s. At a lower nice value the loop's
threads get the CPU before the machine's ordinary work when they wake.

Linux keeps the nice value per thread and a new thread takes its creator's:
:func:`apply_nice` sets it on every thread the process has (rclpy's and Fast
DDS's threads exist once the node does), so the threads created later have it
too. With autogrouping (``/proc/sys/kernel/sched_autogroup_enabled``, on in
most distributions' kernels) the scheduler first shares the CPU equally between
*sessions* and applies a thread's nice only within its session, so a loop
process that leads a session of its own (the supervisor starts it so,
fleet_bringup.processes) also sets its session's nice (``/proc/self/autogroup``);
one started in someone else's session (a terminal, ``ros2 launch``) leaves
that session's alone. Lowering a nice value below the process's own needs root
or CAP_SYS_NICE; without that the process keeps its priority and the caller
logs why. Pure: no rclpy.
"""

from __future__ import annotations

import os

#: Where Linux lists the threads of this process, and its session's scheduling group (autogrouping).
_TASKS = "/proc/self/task"
_AUTOGROUP = "/proc/self/autogroup"

#: The nice value this process was set to (None: not yet): a process of several nodes sets it once.
_applied: int | None = None


def thread_ids() -> list[int]:
    """The ids of this process's threads (just this one off Linux)."""
    try:
        return sorted(int(t) for t in os.listdir(_TASKS))
    except OSError:
        return [0]


def set_process_nice(pid: int, nice: int) -> bool:
    """Run process ``pid`` (a child just started, before it made threads: those take its value) at ``nice``, and
    its session's scheduling group too when it leads its session; False when not permitted (or it is gone)."""
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
        if os.getsid(pid) == pid:
            with open(f"/proc/{pid}/autogroup", "w", encoding="ascii") as f:
                f.write(str(nice))
    except PermissionError:
        return False
    except (ProcessLookupError, FileNotFoundError):  # it exited already; no autogrouping in this kernel
        pass
    return True


def apply_nice(nice: int) -> str | None:
    """Run every thread of this process at ``nice`` (0: leave the priority as it is). Returns None when it is
    done (or nothing was asked), else why it could not be (the priority is then unchanged)."""
    global _applied
    if nice == 0 or _applied == nice:
        return None
    for tid in thread_ids():
        try:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except PermissionError:
            return (f"cannot run at nice {nice}: raising a process's priority needs root or CAP_SYS_NICE; the "
                    f"loop runs at nice {os.getpriority(os.PRIO_PROCESS, 0)}, and a busy machine may delay it past "
                    "what the law tolerates")
        except ProcessLookupError:  # the thread ended meanwhile
            continue
    if os.getsid(0) == os.getpid():  # its own session: its autogroup is its own
        try:
            with open(_AUTOGROUP, "w", encoding="ascii") as f:
                f.write(str(nice))
        except OSError:  # no autogrouping in this kernel: the threads' nice is all there is
            pass
    _applied = nice
    return None

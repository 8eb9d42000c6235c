"""How much of the machine this process may use: cores it is allowed to run on, not cores it sees.

``os.cpu_count()`` counts the machine's cores; a process pinned with ``taskset``, a container
quota or a batch scheduler's cpuset may run on fewer. Oversubscribing them (two torch threads or
eight loader workers on one core) costs far more than it gains, so thread and worker counts are
capped here.
"""

from __future__ import annotations

import os


def usable_cores() -> int:
    """The number of cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return max(1, os.cpu_count() or 1)


def capped_threads(requested: int) -> int:
    """torch intra-op threads for a request (0: one per usable core), at most the usable cores."""
    cores = usable_cores()
    return cores if requested <= 0 else min(requested, cores)


def capped_workers(requested: int, key: str = "data.workers") -> int:
    """Loader worker processes: ``requested`` capped by the usable cores, with a note when capped."""
    cores = usable_cores()
    if requested > cores:
        print(f"note: {key} = {requested} capped to {cores}, the cores this process may use")
        return cores
    return requested

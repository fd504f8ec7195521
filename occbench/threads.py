"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.runs`,
:mod:`occbench.runs.threads`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "CpuSampler": "occbench.runs",
    "MIN_SAMPLE_S": "occbench.runs.threads",
    "THREAD_ENV_VARS": "occbench.runs.threads",
    "ThreadChoice": "occbench.runs.threads",
    "ThreadGovernor": "occbench.runs",
    "auto_threads": "occbench.runs.threads",
    "choose_threads": "occbench.runs.threads",
    "explicit_threads": "occbench.runs",
    "others_busy_from_samples": "occbench.runs.threads",
    "parse_thread_count": "occbench.runs.threads",
    "process_cpu_s": "occbench.runs.threads",
    "read_proc_stat": "occbench.runs.threads",
    "usable_cores": "occbench.runs.threads",
})

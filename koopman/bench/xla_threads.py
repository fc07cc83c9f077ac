"""Confining XLA's CPU threads, for jax_step.py and jax_edae.py (before jax is imported)."""

import os
import sys


def pin_threads(threads):
    """Confine XLA to `threads` CPUs. Only effective before jax is first imported."""
    if "jax" in sys.modules:
        raise RuntimeError("pin_threads must run before jax is imported")
    allowed = sorted(os.sched_getaffinity(0))
    if threads < 1 or threads > len(allowed):
        raise SystemExit(f"--threads {threads}: this process may run on {len(allowed)} CPUs {allowed}")
    os.sched_setaffinity(0, allowed[:threads])
    flags = ["--xla_force_host_platform_device_count=1"]
    if threads == 1:
        flags.append("--xla_cpu_multi_thread_eigen=false")
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", "")] + flags).strip()

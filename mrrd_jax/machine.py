"""Where a figure was measured: one machine-information block for every benchmark and result file."""

from __future__ import annotations

import os
import platform

import jax


def machine_info() -> dict:
    """Where the numbers were measured: platform, processor, CPU model, Python, CPUs, load, JAX backend, devices.

    Every benchmark and evaluation writes this block (one definition, so the fields agree);
    ``load_average_at_start`` is the (1, 5, 15)-minute load average when it is called.
    """
    devices = jax.devices()
    load = load_average()
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "load_average_at_start": load,
        "jax_version": jax.__version__,
        "jax_backend": jax.default_backend(),
        "device_count": len(devices),
        "device_kind": devices[0].device_kind if devices else None,
    }


def load_average() -> list | None:
    """The (1, 5, 15)-minute load average now (None where the platform has none)."""
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def cpu_model() -> str | None:
    """The CPU's model name (Linux ``/proc/cpuinfo``), None where it cannot be read."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None

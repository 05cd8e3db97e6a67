"""Where a figure was measured, and by which code: one machine-information block for every benchmark and
result file, and the code revision an evaluation records with each trial."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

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


def code_revision() -> str:
    """The code that computes now, as one string: ``"git:<commit 12 hex>"`` for a git checkout of the
    package, with ``"+modified"`` where tracked files under ``mrrd_jax/`` differ from that commit,
    else ``"mrrd-jax <version>"`` (an installed copy, or no git to ask).

    Only the package's own files count as modified: an evaluation writing its results into the
    repository does not make its own later trials look like other code.
    """
    from mrrd_jax import __version__

    package = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        # --no-optional-locks: `status` must not take the index lock from a git command the user runs
        # meanwhile (results are often committed while an evaluation writes more)
        try:
            done = subprocess.run(["git", "--no-optional-locks", "-C", str(package.parent), *args],
                                  capture_output=True, text=True, timeout=20, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    top_and_head = (git("rev-parse", "--show-toplevel", "HEAD") or "").splitlines()
    if len(top_and_head) != 2 or Path(top_and_head[0]).resolve() != package.parent:
        return f"mrrd-jax {__version__}"
    commit = top_and_head[1]
    changed = git("status", "--porcelain", "--untracked-files=no", "--", str(package))
    return f"git:{commit[:12]}" + ("+modified" if changed else "")

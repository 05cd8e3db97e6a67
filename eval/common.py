"""Helpers shared by the scripts in ``eval/`` (importable as ``common`` when a script runs from here).

Every script runs as ``python eval/<script>.py`` with the package installed
(``pip install -e .``): Python puts ``eval/`` on the path, so ``import common`` works and
``mrrd_jax`` comes from the installation, with no ``sys.path`` edits.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np

from mrrd_jax.machine import load_average, machine_info

ROOT = Path(__file__).resolve().parents[1]  # the repository
RESULTS = ROOT / "eval" / "results"  # where the scripts write their JSON / Markdown


def write_json(path: str | Path, data: dict) -> Path:
    """Write ``data`` as indented JSON (parents created), atomically: a kill never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float))
    tmp.replace(path)
    return path


def machine_with_load(info: dict) -> dict:
    """The machine block of a benchmark: ``info`` (:func:`machine_info`, taken when the benchmark
    starts) plus ``loadavg_before`` (its load at start) and ``loadavg_after`` (the load now).

    Both are the (1, 5, 15)-minute load averages; wall-clock timings on a shared machine grow with
    the first of them.
    """
    return {**info, "loadavg_before": info.get("load_average_at_start"), "loadavg_after": load_average()}


def run_cell(opt, folder_name: str, keep: str | None, config=None, planner=None) -> tuple[dict, list | None, list | None]:
    """One tuning cell: ``run_eval(opt)`` in ``keep/folder_name`` (kept, resumable) or a temporary
    folder, planned by ``planner`` (None: the bundled model); returns (summary, 1-minute-load
    triple before, after)."""
    import tempfile

    from mrrd_jax.evaluation import run_eval

    with tempfile.TemporaryDirectory() as tmp:
        cell = (Path(keep) if keep else Path(tmp)) / folder_name
        before = load_average()
        summary = run_eval(opt, cell, config=config, progress=False, planner=planner)
        return summary, before, load_average()


def upsert_row(out: str | Path, row: dict, ident: tuple[str, ...], command: str, machine: dict) -> None:
    """Add ``row`` to the ``rows`` of the JSON file ``out``, replacing a row equal on the ``ident``
    fields; written whole after every cell, so a killed sweep keeps what it finished.

    The row records the ``command`` that made it (rows of one file often come from several
    commands); the file's top-level ``command`` and ``machine`` are the latest run's. Every other
    top-level key already in the file (a hand-written ``about`` or ``outcome``) is kept as it was.
    """
    out = Path(out)
    previous = json.loads(out.read_text()) if out.exists() else {}
    key = lambda r: tuple(r.get(f) for f in ident)  # noqa: E731
    kept = [r for r in previous.get("rows", []) if key(r) != key(row)]
    document = {**previous, "rows": kept + [{**row, "command": row.get("command", command)}],
                "command": command, "machine": machine_with_load(machine)}
    write_json(out, document)


def describe_machine(info: dict, cpus: int | None = None) -> str:
    """One line naming the machine of a recorded machine block, for reports.

    Reads both layouts found in result files: :func:`machine_info` (``processor``, ``platform``,
    ``cpu_count``, ``jax_backend``, ``device_kind``, ``device_count``) and the older one of
    ``mrrd-jax eval`` summaries (``processor``, ``platform``, ``jax``, ``backend``, no CPU count).
    ``cpus``: the CPU count where the block has none (e.g. from ``machine_load.json``); the
    cores are left out when neither knows them. E.g. "x86_64 (Linux-...), JAX CPU, 2 cores".
    """
    where = info.get("cpu_model") or info.get("processor") or info.get("machine") or "unknown processor"
    if info.get("platform"):
        where += f" ({info['platform']})"
    backend = str(info.get("jax_backend") or info.get("backend") or "unknown backend")
    text = f"{where}, JAX {backend.upper()}"
    kind, count = info.get("device_kind"), info.get("device_count")
    if backend != "cpu" and kind:
        text += f" ({count} x {kind})" if count and count > 1 else f" ({kind})"
    cores = info.get("cpu_count") or info.get("cpus") or cpus
    return text + (f", {cores} cores" if cores else "")


def clean(value):
    """JSON-safe copy: non-finite floats become None (strict JSON has no NaN / Infinity), numpy
    scalars become Python ones."""
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def uptime() -> str:
    """The output of ``uptime`` (time, uptime, load averages), "n/a" where it cannot run."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "n/a"


__all__ = ["RESULTS", "ROOT", "clean", "describe_machine", "load_average", "machine_info",
           "machine_with_load", "uptime", "write_json"]

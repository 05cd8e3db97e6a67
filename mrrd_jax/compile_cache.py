"""JAX's persistent compilation cache, on by default, so a restarted process does not recompile.

Compiling the planner takes about a minute on a 2-core CPU; with the cache a second process
with the same shapes and config loads the compiled programs from disk in about a second.

Where: ``$MRRD_JAX_COMPILATION_CACHE`` when it names a folder, else
``$XDG_CACHE_HOME/mrrd_jax/xla`` (``~/.cache/mrrd_jax/xla`` without XDG_CACHE_HOME).
Opt out: ``MRRD_JAX_COMPILATION_CACHE=off`` (also ``0``, ``false``, ``no``, ``none``). A cache
folder the user already gave JAX (``JAX_COMPILATION_CACHE_DIR`` or
``jax.config.update("jax_compilation_cache_dir", ...)``) is left alone. Only programs that took
at least a second to compile are stored (JAX's ``jax_persistent_cache_min_compile_time_secs``).

This module imports no JAX unless JAX is already imported: ``import mrrd_jax`` stays light.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV_VAR = "MRRD_JAX_COMPILATION_CACHE"
_OFF = {"off", "0", "false", "no", "none"}


def cache_dir(environ=None) -> Path | None:
    """The folder the cache uses under ``environ`` (default os.environ); None when opted out."""
    environ = os.environ if environ is None else environ
    value = environ.get(ENV_VAR, "").strip()
    if value.lower() in _OFF:
        return None
    if value:
        return Path(value).expanduser()
    base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "mrrd_jax" / "xla"


def enable_compilation_cache(environ=None) -> Path | None:
    """Point JAX's persistent cache at :func:`cache_dir` unless opted out or already set.

    Before JAX is imported this sets ``JAX_COMPILATION_CACHE_DIR`` (JAX reads it at import);
    after, it updates ``jax.config``. Returns the folder in use by this call, None when it left
    the setting alone.
    """
    environ = os.environ if environ is None else environ
    folder = cache_dir(environ)
    if folder is None or environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    if "jax" in sys.modules:
        import jax

        if jax.config.jax_compilation_cache_dir:
            return None
        jax.config.update("jax_compilation_cache_dir", str(folder))
    else:
        environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)
    return folder


__all__ = ["ENV_VAR", "cache_dir", "enable_compilation_cache"]

"""jax's persistent compilation cache, on by default, so each machine compiles
an engine once rather than every process.

The cache lives in ``$XDG_CACHE_HOME/jaxwave`` (else ``~/.cache/jaxwave``).
``JAXWAVE_CACHE=DIR`` moves it and ``JAXWAVE_CACHE=0`` turns it off. It holds
compiled XLA programs only, keyed by jax on the program, its shapes, the
compiler options and the jax version, so a result never depends on it: a
cached program is the program the compiler would build again.

XLA's CPU loader logs an error for every program it loads from the cache,
because it takes two LLVM tuning attributes the compiler records
(``+prefer-no-gather``, ``+prefer-no-scatter``) for CPU features the host
lacks (openxla/xla#44565); the programs load and run as compiled. With the
cache on, :func:`quiet_cached_loads` raises XLA's C++ log threshold, unless
the user set ``TF_CPP_MIN_LOG_LEVEL``, before jax loads XLA.
"""

from __future__ import annotations

import os
from pathlib import Path

OFF = ("0", "off", "false", "no", "")


def cache_directory(environ=None) -> Path | None:
    """The compilation cache directory that ``environ`` (default ``os.environ``) selects, or None when off."""
    environ = os.environ if environ is None else environ
    chosen = environ.get("JAXWAVE_CACHE")
    if chosen is not None:
        return None if chosen.strip().lower() in OFF else Path(chosen).expanduser()
    base = environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaxwave"


def enable_compilation_cache(environ=None) -> Path | None:
    """Point jax's persistent cache at :func:`cache_directory` (every program
    however short its compile); returns the directory, or None when the
    cache is off or its directory cannot be made."""
    directory = cache_directory(environ)
    if directory is None:
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(directory, os.W_OK):
        return None
    import jax
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return directory


def quiet_cached_loads(environ=None):
    """With the cache on, show only XLA's fatal C++ messages unless
    ``TF_CPP_MIN_LOG_LEVEL`` is set (read once, when jax first loads XLA)."""
    environ = os.environ if environ is None else environ
    if cache_directory(environ) is not None:
        environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

"""Building and loading the compiled contact kernel.

The source ``contacts.cc`` is compiled on first use with the machine's C++
compiler against the running jaxlib's FFI headers and kept in the cache
directory (:func:`jaxwave.compile_cache.cache_directory`, else a temporary
one), keyed by the source, the compiler command and the jaxlib version.
``JAXWAVE_KERNEL=xla`` keeps the XLA kernel; so does a machine without a
compiler (with a warning).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import jax

from ...compile_cache import cache_directory

SOURCE = Path(__file__).with_name("contacts.cc")
KERNELS = ("native", "xla")


def requested_kernel(environ=None) -> str:
    """The kernel ``JAXWAVE_KERNEL`` asks for: "native" (the default) or "xla"."""
    environ = os.environ if environ is None else environ
    kernel = environ.get("JAXWAVE_KERNEL", "native").strip().lower()
    if kernel not in KERNELS:
        raise ValueError(f"JAXWAVE_KERNEL must be one of {KERNELS}, got {kernel!r}")
    return kernel


def _compile_command(compiler: str, output: Path) -> list[str]:
    # -fno-trapping-math lets the Mindlin loop compute both sides of a select
    # (it changes no value); -ffp-contract=off keeps a * b + c two roundings.
    return [compiler, "-O3", "-fno-math-errno", "-fno-trapping-math", "-ffp-contract=off", "-std=c++17",
            "-shared", "-fPIC", f"-I{jax.ffi.include_dir()}", str(SOURCE), "-o", str(output)]


def library_file(compiler: str) -> Path:
    """Where the compiled kernel for ``compiler`` lives (a name that changes with the
    source, the command and the jaxlib version)."""
    import jaxlib
    key = hashlib.sha256()
    key.update(SOURCE.read_bytes())
    key.update(" ".join(_compile_command(compiler, Path("out"))).encode())
    key.update(f"{jaxlib.__version__} {platform.machine()} {platform.system()}".encode())
    base = cache_directory() or Path(tempfile.gettempdir()) / f"jaxwave-{os.getuid()}"
    return base / "native" / f"contacts-{key.hexdigest()[:16]}.so"


def _build(compiler: str) -> Path:
    target = library_file(compiler)
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_suffix(f".{os.getpid()}.partial")
    subprocess.run(_compile_command(compiler, partial), check=True, capture_output=True, text=True)
    os.replace(partial, target)   # another process may have built it too: the same bytes
    return target


def load_library() -> ctypes.CDLL | None:
    """The compiled kernel library, built once per machine; None (with a
    RuntimeWarning) where it cannot be built or loaded."""
    compiler = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    try:
        if compiler is None:
            raise FileNotFoundError("no C++ compiler (c++, g++ or $CXX) on PATH")
        return ctypes.CDLL(str(_build(compiler)))
    except (OSError, subprocess.CalledProcessError) as error:
        detail = getattr(error, "stderr", None) or error
        warnings.warn(f"jaxwave: the compiled contact kernel is unavailable ({detail}); using the XLA kernel",
                      RuntimeWarning, stacklevel=3)
        return None

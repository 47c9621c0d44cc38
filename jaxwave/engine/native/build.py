"""Building and loading the compiled contact kernel.

The source ``contacts.cc`` is compiled on first use with the machine's C++
compiler (``c++``, ``g++``, or the command ``CXX`` names, split into words
as a shell splits them) against the running jaxlib's FFI headers. The
library is named by a key of the source, the compiler command, the
compiler's ``--version`` text and the jaxlib version, and kept in the
``native`` folder of the cache directory
(:func:`jaxwave.compile_cache.cache_directory`). With the cache off, or its
folder not writable, it goes to a private folder, ``<tmp>/jaxwave-<uid>/native``.

Nothing another account could have written is loaded: a folder the library
is loaded from must be a real folder (not a symbolic link) of this account
that neither its group nor others can write (folders are made with mode
0700). Where the private folder fails that check, the kernel is built in a
new folder of this process's own (``tempfile.mkdtemp``), with a warning.

A build goes to a unique file in the target folder, is checked, and is
renamed into place, one process building at a time (a lock file beside the
library); its size and SHA-256 digest are written beside it
(``contacts-<key>.json``). Before it is loaded a library's size, digest and
the kernel's symbol (``JaxwaveContacts``, read from the ELF dynamic symbol
table: nothing of the file runs) are checked, so a truncated or foreign
file is never loaded: it is removed and built again, with a
RuntimeWarning. The compiler gets ``JAXWAVE_BUILD_TIMEOUT`` seconds
(default 300) and a "compiling" line on stderr.

``JAXWAVE_KERNEL=xla`` keeps the XLA kernel. Where the kernel cannot be
built or loaded (no compiler, a failed or timed-out build) the default
falls back to the XLA kernel with a RuntimeWarning; an explicit
``JAXWAVE_KERNEL=native`` raises a RuntimeError saying why instead.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import hashlib
import json
import math
import os
import platform
import shlex
import shutil
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import jax

from ...compile_cache import cache_directory

SOURCE = Path(__file__).with_name("contacts.cc")
HEADERS = ("inline.h", "law.h", "dual.h", "scene.h", "blocks.h", "tangent.h", "adjoint.h")   # what SOURCE includes
KERNELS = ("native", "xla")
SYMBOL = "JaxwaveContacts"
COMPILING = "jaxwave: compiling the contact kernel (once per machine) ..."
DEFAULT_TIMEOUT = 300.0
STDERR_TAIL = 2000   # characters of a failed command's stderr quoted in the message


class KernelUnavailable(Exception):
    """Why the compiled kernel cannot be built or loaded on this machine."""


def requested_kernel(environ=None) -> str:
    """The kernel ``JAXWAVE_KERNEL`` asks for: "native" (the default) or "xla"."""
    environ = os.environ if environ is None else environ
    kernel = environ.get("JAXWAVE_KERNEL", "native").strip().lower()
    if kernel not in KERNELS:
        raise ValueError(f"JAXWAVE_KERNEL must be one of {KERNELS}, got {kernel!r}")
    return kernel


def build_timeout(environ=None) -> float:
    """The compiler's time limit, s: ``JAXWAVE_BUILD_TIMEOUT`` (default 300)."""
    environ = os.environ if environ is None else environ
    text = environ.get("JAXWAVE_BUILD_TIMEOUT", "").strip()
    if not text:
        return DEFAULT_TIMEOUT
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"JAXWAVE_BUILD_TIMEOUT must be a number of seconds > 0, got {text!r}")
    return seconds


def compiler_command(environ=None) -> list[str]:
    """The C++ compiler as a command: ``CXX`` split into words as a shell
    splits them, else ``c++`` or ``g++`` found on PATH."""
    environ = os.environ if environ is None else environ
    text = environ.get("CXX", "").strip()
    if not text:
        found = shutil.which("c++") or shutil.which("g++")
        if found is None:
            raise KernelUnavailable("no C++ compiler (c++, g++ or $CXX) on PATH")
        return [found]
    try:
        words = shlex.split(text)
    except ValueError as error:
        raise KernelUnavailable(f"CXX={text!r} cannot be split into words ({error})") from None
    if not words or shutil.which(words[0]) is None:
        raise KernelUnavailable(f"CXX={text!r} names no program on PATH")
    return words


def _compile_command(compiler: list[str], output: Path) -> list[str]:
    # -fno-trapping-math lets the Mindlin loop compute both sides of a select
    # (it changes no value); -ffp-contract=off keeps a * b + c two roundings.
    return [*compiler, "-O3", "-fno-math-errno", "-fno-trapping-math", "-ffp-contract=off", "-std=c++17",
            "-shared", "-fPIC", f"-I{jax.ffi.include_dir()}", str(SOURCE), "-o", str(output)]


def _run(command: list[str], timeout: float) -> str:
    """The standard output of ``command``; KernelUnavailable where it fails or
    runs longer than ``timeout`` s (then its whole process group is killed)."""
    try:
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   errors="replace", start_new_session=True)
    except OSError as error:
        raise KernelUnavailable(f"{command[0]} cannot run ({error})") from None
    with process:
        try:
            stdout, stderr = process.communicate(timeout=timeout)
        except BaseException as error:   # a timeout or Ctrl-C: the compiler is in its own session
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            if isinstance(error, subprocess.TimeoutExpired):
                raise KernelUnavailable(f"`{shlex.join(command)}` did not finish within {timeout:g} s "
                                        "(JAXWAVE_BUILD_TIMEOUT sets the limit)") from None
            raise
    if process.returncode != 0:
        raise KernelUnavailable(f"`{shlex.join(command)}` failed with status {process.returncode}: "
                                f"{stderr.strip()[-STDERR_TAIL:]}")
    return stdout


def library_name(compiler: list[str], version: str) -> str:
    """The kernel library's file name for ``compiler`` (whose ``--version``
    prints ``version``): it changes with the source and its headers, the command, the
    compiler's version and the jaxlib version."""
    import jaxlib
    key = hashlib.sha256()
    sources = b"".join(SOURCE.with_name(name).read_bytes() for name in (SOURCE.name, *HEADERS))
    for part in (sources, shlex.join(_compile_command(compiler, Path("out"))).encode(),
                 version.encode(), f"{jaxlib.__version__} {platform.machine()} {platform.system()}".encode()):
        key.update(hashlib.sha256(part).digest())
    return f"contacts-{key.hexdigest()[:16]}.so"


def _untrusted(folder: Path) -> str | None:
    """Why another account could have put a file in ``folder`` (None where none
    could): a symbolic link, another owner, or writable by its group or others."""
    info = folder.lstat()
    if stat.S_ISLNK(info.st_mode):
        return f"{folder} is a symbolic link"
    if not stat.S_ISDIR(info.st_mode):
        return f"{folder} is not a folder"
    if info.st_uid != os.geteuid():
        return f"{folder} belongs to another account (uid {info.st_uid})"
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"{folder} can be written by other accounts (mode {stat.S_IMODE(info.st_mode):o})"
    return None


def _make_folder(folder: Path) -> bool:
    """Make ``folder`` (mode 0700) unless something of that name exists; whether something does now."""
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except FileExistsError:   # a file or a link of that name: _untrusted says which
        pass
    except OSError:
        return False
    return True


def _unusable(folder: Path) -> str | None:
    """Why ``folder`` cannot hold the kernel (None where it can): it cannot be
    made, another account could write to it, or it is not writable."""
    if not _make_folder(folder):
        return f"{folder} cannot be made"
    problem = _untrusted(folder)
    if problem is None and not os.access(folder, os.W_OK):
        return f"{folder} is not writable"
    return problem


def _private_folder() -> Path:
    """``<tmp>/jaxwave-<uid>/native``, checked; where it is unusable (another
    account could write to it), a new folder of this process's own, removed at exit."""
    base = Path(tempfile.gettempdir()) / f"jaxwave-{os.geteuid()}"
    problem = _unusable(base) or _unusable(base / "native")
    if problem is None:
        return base / "native"
    folder = Path(tempfile.mkdtemp(prefix="jaxwave-native-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    warnings.warn(f"jaxwave: {problem}, so the contact kernel is not loaded from it; "
                  f"building it in {folder} for this process", RuntimeWarning, stacklevel=2)
    return folder


def kernel_folder() -> Path:
    """The folder the kernel library is built in and loaded from: the cache
    directory's ``native`` folder where it is usable, else the private one
    (with a RuntimeWarning where another account could write to the first)."""
    cache = cache_directory()
    if cache is not None and _make_folder(cache / "native"):
        folder = cache / "native"
        problem = _untrusted(folder)
        if problem is None and os.access(folder, os.W_OK):
            return folder
        if problem is not None:
            warnings.warn(f"jaxwave: {problem}, so the contact kernel is not loaded from it; "
                          "using a private folder", RuntimeWarning, stacklevel=2)
    return _private_folder()


def _elf_exports(data: bytes) -> frozenset[str] | None:
    """The names a 64-bit ELF file ``data`` defines in its dynamic symbol table,
    read from its bytes (empty for anything else); None on macOS, whose
    libraries are not ELF."""
    if sys.platform == "darwin":
        return None
    if data[:5] != b"\x7fELF\x02" or data[5] not in (1, 2):
        return frozenset()
    order = "<" if data[5] == 1 else ">"
    try:
        header = struct.unpack_from(order + "16sHHIQQQIHHHHHH", data)
        section_offset, section_size, n_sections = header[6], header[11], header[12]
        sections = [struct.unpack_from(order + "IIQQQQIIQQ", data, section_offset + i * section_size)
                    for i in range(n_sections)]
        names = set()
        for _, kind, _, _, offset, size, link, _, _, entry_size in sections:
            if kind != 11 or entry_size == 0:   # SHT_DYNSYM
                continue
            strings_offset, strings_size = sections[link][4], sections[link][5]
            strings = data[strings_offset:strings_offset + strings_size]
            for k in range(size // entry_size):
                name, _, _, section_index, _, _ = struct.unpack_from(order + "IBBHQQ", data, offset + k * entry_size)
                if section_index != 0:   # defined here, not imported
                    names.add(strings[name:strings.index(b"\0", name)].decode(errors="replace"))
        return frozenset(names)
    except (struct.error, IndexError, ValueError):
        return frozenset()


def _symbol_problem(data: bytes) -> str | None:
    """Why the library bytes ``data`` are not the kernel's (None where they are)."""
    exports = _elf_exports(data)
    if exports is None or SYMBOL in exports:
        return None
    return f"is not a shared library exporting {SYMBOL}"


def _record_file(library: Path) -> Path:
    return library.with_suffix(".json")


def _problem(library: Path) -> str | None:
    """Why ``library`` is not the kernel built for its name (None where it is):
    missing, its size or digest not those recorded when it was built, or
    without the kernel's symbol. Read from its bytes: nothing of it runs."""
    try:
        data = library.read_bytes()
    except FileNotFoundError:
        return "is missing"
    record = _record_file(library)
    try:
        recorded = json.loads(record.read_text())
        size, digest = recorded["size"], recorded["sha256"]
    except (OSError, ValueError, TypeError, KeyError):
        return f"has no readable record of its size and digest ({record.name})"
    if size != len(data):
        return f"is {len(data)} bytes, not the {size} it had when built (truncated or replaced)"
    if digest != hashlib.sha256(data).hexdigest():
        return "does not have the SHA-256 digest it had when built (corrupted or replaced)"
    return _symbol_problem(data)


def _replace_text(path: Path, text: str):
    """Write ``text`` to ``path`` through a unique file beside it, renamed into place."""
    descriptor, name = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".partial")
    with os.fdopen(descriptor, "w") as handle:
        handle.write(text)
    os.replace(name, path)


def _compile(compiler: list[str], library: Path, timeout: float):
    """Build the kernel into a unique file beside ``library``, check it, record
    its size and digest, and rename it into place."""
    descriptor, name = tempfile.mkstemp(dir=library.parent, prefix=library.name + ".", suffix=".partial")
    os.close(descriptor)
    partial = Path(name)
    try:
        print(COMPILING, file=sys.stderr, flush=True)
        _run(_compile_command(compiler, partial), timeout)
        data = partial.read_bytes()
        problem = _symbol_problem(data)
        if problem is not None:
            raise KernelUnavailable(f"what `{shlex.join(compiler)}` built {problem}")
        _replace_text(_record_file(library), json.dumps(dict(size=len(data), sha256=hashlib.sha256(data).hexdigest())))
        os.replace(partial, library)
    finally:
        partial.unlink(missing_ok=True)


@contextlib.contextmanager
def _build_lock(library: Path):
    """Hold the exclusive lock on ``library``'s lock file (one builder at a time)."""
    import fcntl   # POSIX; imported here so that a machine without it reaches the XLA fallback
    with open(library.with_suffix(".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def built_library(compiler: list[str], timeout: float) -> Path:
    """The checked kernel library for ``compiler``: the one in
    :func:`kernel_folder`, else built there (a bad one is removed and built
    again, with a RuntimeWarning)."""
    version = _run([*compiler, "--version"], timeout)
    library = kernel_folder() / library_name(compiler, version)
    if _problem(library) is None:
        return library
    with _build_lock(library):
        problem = _problem(library)   # another process may have built it meanwhile
        if problem is None:
            return library
        if library.exists():
            warnings.warn(f"jaxwave: the contact kernel {library} {problem}; removing it and building it again",
                          RuntimeWarning, stacklevel=2)
            library.unlink()
        _compile(compiler, library, timeout)
    return library


def _native_demanded(environ=None) -> bool:
    """Whether ``JAXWAVE_KERNEL`` names the compiled kernel explicitly."""
    environ = os.environ if environ is None else environ
    return "JAXWAVE_KERNEL" in environ and requested_kernel(environ) == "native"


def load_library() -> ctypes.CDLL | None:
    """The compiled kernel library, built once per machine. Where it cannot be
    built or loaded: None with a RuntimeWarning, or a RuntimeError with
    ``JAXWAVE_KERNEL=native``."""
    timeout = build_timeout()
    try:
        library_path = built_library(compiler_command(), timeout)
        try:
            library = ctypes.CDLL(str(library_path))
        except OSError as error:
            raise KernelUnavailable(f"{library_path} cannot be loaded ({error})") from None
        if not hasattr(library, SYMBOL):
            raise KernelUnavailable(f"{library_path} exports no {SYMBOL}")
        return library
    except (KernelUnavailable, OSError) as error:
        if _native_demanded():
            raise RuntimeError(f"JAXWAVE_KERNEL=native, but the compiled contact kernel is unavailable: {error}") \
                from None
        warnings.warn(f"jaxwave: the compiled contact kernel is unavailable ({error}); using the XLA kernel",
                      RuntimeWarning, stacklevel=3)
        return None

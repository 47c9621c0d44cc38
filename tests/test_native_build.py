"""Building and loading the compiled contact kernel (jaxwave.engine.native.build)
with stand-in compilers: shell scripts, given as CXX, that copy a small
library made by the real C compiler, or hang, write garbage, or make a
library without the kernel's symbol. Nothing here compiles contacts.cc."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from jaxwave.engine.native import build

pytestmark = pytest.mark.skipif(shutil.which("cc") is None or not sys.platform.startswith("linux"),
                                reason="needs a C compiler (cc) and ELF libraries")

VERSION = "fake c++ 1.0\n"
NOT_THE_KERNEL = r"is not a shared library exporting JaxwaveContacts\); using the XLA kernel"
SOURCES = {
    "kernel": "int JaxwaveContacts(void) { return 42; }\n",
    "other": "int SomethingElse(void) { return 1; }\n",
    "planted": """#include <stdio.h>
#include <stdlib.h>
__attribute__((constructor)) static void plant(void) {
  const char *marker = getenv("JAXWAVE_TEST_MARKER");
  FILE *f = marker ? fopen(marker, "w") : NULL;
  if (f) fclose(f);
}
int JaxwaveContacts(void) { return 666; }
""",
}


@pytest.fixture(scope="module")
def libraries(tmp_path_factory):
    """Small shared libraries by name: "kernel" exports JaxwaveContacts (it
    returns 42), "other" does not, "planted" does (666) and, when loaded,
    its constructor creates the file $JAXWAVE_TEST_MARKER."""
    folder = tmp_path_factory.mktemp("libraries")
    made = {}
    for name, text in SOURCES.items():
        (folder / f"{name}.c").write_text(text)
        made[name] = folder / f"{name}.so"
        subprocess.run(["cc", "-shared", "-fPIC", "-o", made[name], folder / f"{name}.c"], check=True)
    return made


def _compiler(folder: Path, body: str) -> Path:
    """A stand-in C++ compiler in ``folder``: ``--version`` prints the text of
    its file ``version`` (VERSION at first); a compile runs the shell ``body``
    with the output path in $out, after logging its arguments to ``calls``."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "version").write_text(VERSION)
    script = folder / "fake-cxx"
    script.write_text(f"""#!/bin/sh
case " $* " in *" --version "*) exec cat '{folder}/version';; esac
echo "$@" >> '{folder}/calls'
while [ "$#" -gt 1 ]; do [ "$1" = -o ] && out="$2"; shift; done
{body}
""")
    script.chmod(0o755)
    return script


@pytest.fixture
def machine(tmp_path, monkeypatch):
    """An empty cache (``tmp_path/cache``) and temporary folder (``tmp_path/tmp``)
    and no JAXWAVE_KERNEL, JAXWAVE_BUILD_TIMEOUT or CXX."""
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    monkeypatch.setenv("JAXWAVE_CACHE", str(tmp_path / "cache"))
    for name in ("JAXWAVE_KERNEL", "JAXWAVE_BUILD_TIMEOUT", "CXX"):
        monkeypatch.delenv(name, raising=False)
    return tmp_path


def _calls(script: Path) -> int:
    calls = script.with_name("calls")
    return len(calls.read_text().splitlines()) if calls.exists() else 0


def test_the_library_is_built_once_checked_and_recorded(machine, libraries, monkeypatch, capfd):
    script = _compiler(machine / "cxx", f"cp '{libraries['kernel']}' \"$out\"")
    monkeypatch.setenv("CXX", str(script))
    monkeypatch.setenv("JAXWAVE_KERNEL", "native")
    library = build.load_library()
    assert library.JaxwaveContacts() == 42
    assert capfd.readouterr().err.strip() == build.COMPILING
    path = Path(library._name)
    assert path.parent == machine / "cache" / "native" and (path.parent.stat().st_mode & 0o777) == 0o700
    record = json.loads(path.with_suffix(".json").read_text())
    assert record["size"] == path.stat().st_size and len(record["sha256"]) == 64
    assert build.load_library()._name == str(path) and _calls(script) == 1
    assert capfd.readouterr().err == ""
    assert not list(path.parent.glob("*.partial"))


def test_the_compilers_version_is_part_of_the_key(machine, libraries, monkeypatch, capfd):
    script = _compiler(machine / "cxx", f"cp '{libraries['kernel']}' \"$out\"")
    monkeypatch.setenv("CXX", str(script))
    first = build.load_library()._name
    script.with_name("version").write_text("fake c++ 2.0\n")
    second = build.load_library()._name
    assert first != second and _calls(script) == 2
    assert capfd.readouterr().err.count(build.COMPILING) == 2


def _plant(folder: Path, name: str, planted: Path):
    """``planted`` as the library ``name`` in ``folder``, with a record of its
    true size and digest: only the folder check can refuse it."""
    folder.mkdir(mode=0o700, parents=True)
    data = planted.read_bytes()
    (folder / name).write_bytes(data)
    (folder / name).with_suffix(".json").write_text(
        json.dumps(dict(size=len(data), sha256=hashlib.sha256(data).hexdigest())))


@pytest.mark.parametrize("exposure", ["world-writable", "another account's"])
def test_a_library_in_a_folder_another_account_could_write_is_never_loaded(machine, libraries, monkeypatch,
                                                                           exposure):
    """With the cache off the kernel goes to <tmp>/jaxwave-<uid>/native. A
    library planted there, with a true record of itself, is neither loaded
    nor run while another account could have put it there; the kernel is
    built in a private folder of the process instead."""
    if exposure == "another account's" and os.geteuid() != 0:
        pytest.skip("giving a folder to another account needs root")
    script = _compiler(machine / "cxx", f"cp '{libraries['kernel']}' \"$out\"")
    monkeypatch.setenv("CXX", str(script))
    monkeypatch.setenv("JAXWAVE_CACHE", "0")
    marker = machine / "planted-code-ran"
    monkeypatch.setenv("JAXWAVE_TEST_MARKER", str(marker))
    base = machine / "tmp" / f"jaxwave-{os.geteuid()}"
    _plant(base / "native", build.library_name(build.compiler_command(), VERSION), libraries["planted"])
    if exposure == "world-writable":
        (base / "native").chmod(0o777)
    else:
        os.chown(base, 12345, 12345)
    with pytest.warns(RuntimeWarning, match="can be written by other accounts|belongs to another account"):
        library = build.load_library()
    assert library.JaxwaveContacts() == 42 and not marker.exists()
    assert Path(library._name).parent.parent == machine / "tmp" and base not in Path(library._name).parents
    (base / "native").chmod(0o700)
    os.chown(base, os.geteuid(), os.getegid())
    assert build.load_library().JaxwaveContacts() == 666 and marker.exists()   # the planting was effective


def test_a_truncated_library_is_rebuilt_in_a_new_process_not_loaded(machine, libraries, monkeypatch):
    """A cached library cut to half its size (loading it is a SIGBUS) is
    found by its size, removed and rebuilt, with a warning, by the next process."""
    script = _compiler(machine / "cxx", f"cp '{libraries['kernel']}' \"$out\"")
    monkeypatch.setenv("CXX", str(script))
    path = build.built_library(build.compiler_command(), 60.0)
    size = path.stat().st_size
    with open(path, "r+b") as handle:
        handle.truncate(size // 2)
    crash = subprocess.run([sys.executable, "-c", f"import ctypes; ctypes.CDLL({str(path)!r})"])
    assert crash.returncode == -7   # SIGBUS: what loading the truncated file does
    child = subprocess.run([sys.executable, "-c", "from jaxwave.engine.native.build import load_library\n"
                            "print(load_library().JaxwaveContacts())"],
                           env=dict(os.environ), capture_output=True, text=True, timeout=120)
    assert child.returncode == 0, child.stderr
    assert child.stdout.strip() == "42"
    assert f"is {size // 2} bytes, not the {size} it had when built" in child.stderr
    assert "removing it and building it again" in child.stderr and build.COMPILING in child.stderr
    assert path.stat().st_size == size and _calls(script) == 2


@pytest.mark.parametrize("damage,message", [
    ("garbage", "has no readable record of its size and digest"),
    ("other library", "is not a shared library exporting JaxwaveContacts"),
    ("flipped byte", "does not have the SHA-256 digest it had when built"),
])
def test_a_bad_file_at_the_kernels_path_is_removed_and_rebuilt(machine, libraries, monkeypatch, damage, message):
    script = _compiler(machine / "cxx", f"cp '{libraries['kernel']}' \"$out\"")
    monkeypatch.setenv("CXX", str(script))
    path = machine / "cache" / "native" / build.library_name(build.compiler_command(), VERSION)
    if damage == "garbage":
        path.parent.mkdir(parents=True)
        path.write_text("garbage")
    elif damage == "other library":
        _plant(path.parent, path.name, libraries["other"])
    else:
        build.built_library(build.compiler_command(), 60.0)
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(data)
    with pytest.warns(RuntimeWarning, match=message):
        library = build.load_library()
    assert library.JaxwaveContacts() == 42 and library._name == str(path)


def test_a_compiler_that_hangs_is_stopped_at_the_timeout(machine, monkeypatch, capfd):
    """The compiler (a shell and its child, which sleeps) is killed after
    JAXWAVE_BUILD_TIMEOUT s: a warning and the XLA kernel, or an error with
    JAXWAVE_KERNEL=native; nothing is left running."""
    script = _compiler(machine / "cxx", f"sleep 600 & echo $! > '{machine}/sleeper'; wait")
    monkeypatch.setenv("CXX", str(script))
    monkeypatch.setenv("JAXWAVE_BUILD_TIMEOUT", "0.5")
    started = time.monotonic()
    with pytest.warns(RuntimeWarning, match=r"did not finish within 0.5 s .*using the XLA kernel"):
        assert build.load_library() is None
    assert time.monotonic() - started < 10
    assert capfd.readouterr().err.strip() == build.COMPILING
    monkeypatch.setenv("JAXWAVE_KERNEL", "native")
    with pytest.raises(RuntimeError, match="JAXWAVE_KERNEL=native, but .* did not finish within 0.5 s"):
        build.load_library()
    sleeper = Path(f"/proc/{(machine / 'sleeper').read_text().strip()}/stat")
    deadline = time.monotonic() + 5
    while sleeper.exists() and sleeper.read_text().split(")")[-1].split()[0] != "Z" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not sleeper.exists() or sleeper.read_text().split(")")[-1].split()[0] == "Z"


def test_the_build_timeout_variable_is_checked():
    assert build.build_timeout({}) == 300.0
    assert build.build_timeout({"JAXWAVE_BUILD_TIMEOUT": "20"}) == 20.0
    for bad in ("0", "-1", "soon", "inf"):
        with pytest.raises(ValueError, match="JAXWAVE_BUILD_TIMEOUT must be a number of seconds > 0"):
            build.build_timeout({"JAXWAVE_BUILD_TIMEOUT": bad})


def test_a_broken_build_is_not_kept(machine, libraries, monkeypatch):
    """A compiler that writes garbage once: that build is refused and leaves
    nothing behind, so the next attempt builds the kernel."""
    script = _compiler(machine / "cxx", f"""if [ -e '{machine}/broke' ]; then cp '{libraries['kernel']}' "$out"
else touch '{machine}/broke'; echo garbage > "$out"; fi""")
    monkeypatch.setenv("CXX", str(script))
    with pytest.warns(RuntimeWarning, match=NOT_THE_KERNEL):
        assert build.load_library() is None
    assert sorted(p.suffix for p in (machine / "cache" / "native").iterdir()) == [".lock"]
    assert build.load_library().JaxwaveContacts() == 42 and _calls(script) == 2


def test_a_library_without_the_kernels_symbol_is_refused_plainly(machine, libraries, monkeypatch):
    script = _compiler(machine / "cxx", f"cp '{libraries['other']}' \"$out\"")
    monkeypatch.setenv("CXX", str(script))
    with pytest.warns(RuntimeWarning, match=NOT_THE_KERNEL):
        assert build.load_library() is None
    monkeypatch.setenv("JAXWAVE_KERNEL", "native")
    with pytest.raises(RuntimeError, match="JAXWAVE_KERNEL=native, but .* exporting JaxwaveContacts"):
        build.load_library()


@pytest.mark.parametrize("unusable", ["under a file", "read-only"])
def test_an_unusable_cache_folder_sends_the_kernel_to_the_private_folder(machine, libraries, monkeypatch,
                                                                          recwarn, unusable):
    if unusable == "read-only" and os.geteuid() == 0:
        pytest.skip("root writes to read-only folders")
    script = _compiler(machine / "cxx", f"cp '{libraries['kernel']}' \"$out\"")
    monkeypatch.setenv("CXX", str(script))
    if unusable == "under a file":
        (machine / "file").write_text("")
        monkeypatch.setenv("JAXWAVE_CACHE", str(machine / "file" / "cache"))
    else:
        (machine / "cache").mkdir(mode=0o555)
    library = build.load_library()
    private = machine / "tmp" / f"jaxwave-{os.geteuid()}"
    assert library.JaxwaveContacts() == 42 and Path(library._name).parent == private / "native"
    assert (private.stat().st_mode & 0o777) == 0o700 and not recwarn.list


def test_cxx_is_split_as_a_shell_splits_it(machine, libraries, monkeypatch):
    script = _compiler(machine / "my compilers", f"cp '{libraries['kernel']}' \"$out\"")
    monkeypatch.setenv("CXX", f"'{script}' -O2")
    assert build.compiler_command() == [str(script), "-O2"]
    assert build.load_library().JaxwaveContacts() == 42
    assert script.with_name("calls").read_text().startswith("-O2 -O3 ")
    monkeypatch.setenv("CXX", "g++ 'unclosed")
    with pytest.warns(RuntimeWarning, match="CXX=\"g\\+\\+ 'unclosed\" cannot be split into words"):
        assert build.load_library() is None


def test_two_builds_at_once_compile_once(machine, libraries, monkeypatch):
    """Two threads ask for the library at once from a slow compiler: one
    builds (a unique file renamed into place) while the other waits on
    the lock and then loads what it built."""
    script = _compiler(machine / "cxx", f"sleep 0.3; cp '{libraries['kernel']}' \"$out\"")
    monkeypatch.setenv("CXX", str(script))
    paths = []
    threads = [threading.Thread(target=lambda: paths.append(build.built_library(build.compiler_command(), 60.0)))
               for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(paths) == 2 and paths[0] == paths[1] and _calls(script) == 1
    assert sorted(p.suffix for p in paths[0].parent.iterdir()) == [".json", ".lock", ".so"]

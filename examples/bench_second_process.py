"""A second ``jaxwave pulse`` process against the first, with the persistent
compilation cache (jaxwave.compile_cache): both run

    jaxwave pulse seed-1000Pa --kind P --amplitude 1e-3 --duration 1e-3

in new processes on a fresh cache folder; the first fills it, the second
finds every program there. A third run with ``JAXWAVE_CACHE=0`` is the
process without the cache. Prints each wall time and the ratios.

    python examples/bench_second_process.py [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

COMMAND = [sys.executable, "-m", "jaxwave.cli", "pulse", "seed-1000Pa", "--kind", "P", "--amplitude", "1e-3",
           "--duration", "1e-3"]


def wall(environ) -> float:
    """s: the wall time of one ``jaxwave pulse`` process under ``environ``."""
    start = time.perf_counter()
    subprocess.run(COMMAND, env=environ, check=True, capture_output=True)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2, help="fresh caches to time (best kept)")
    args = parser.parse_args()
    first, second, uncached = [], [], []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as cache:
            environ = dict(os.environ, JAXWAVE_CACHE=cache)
            first.append(wall(environ))
            second.append(wall(environ))
        uncached.append(wall(dict(os.environ, JAXWAVE_CACHE="0")))
    a, b, c = min(first), min(second), min(uncached)
    print(f"first process (fills the cache): {a:6.1f} s")
    print(f"second process (cache filled):    {b:6.1f} s  = {b / a:.2f} x the first")
    print(f"a process without the cache:      {c:6.1f} s  = {c / a:.2f} x the first")


if __name__ == "__main__":
    main()

"""Where a step's time goes: an XLA-level profile of the P-pulse engine,
each compiled kernel charged to the jaxwave source line it came from.

    python examples/profile_step.py [--column seed-1000Pa] [--friction 0.5] [--records 100] [--top 25]

It runs one jitted chunk of the 1 mm P-pulse scene (records every 4 steps,
25 bins) under ``jax.profiler`` with a Perfetto trace, reads the time of
every XLA kernel (fusion) from the trace, and names each kernel by the
innermost jaxwave line of its root instruction (from the stack frames in the
compiled HLO). Kernels that run once per plain step, once per record step
and at neighbour rebuilds are tabled apart. The profiler adds overhead, so
read the shares, not the absolute microseconds.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import tempfile

import jax

import jaxwave as jw
from jaxwave.pulse_drive import pulse_scene
from jaxwave.engine.build import EngineSpec, allocate_body_rows, allocate_neighbors, make_engine
from jaxwave.engine.observers import BinSpec
from jaxwave.engine.runs import _particles

RECORD_EVERY = 4


def _table(lines, name):
    start = lines.index(name) + 1
    out = {}
    for line in lines[start:]:
        if not line.strip():
            break
        key, value = line.split(" ", 1)
        out[int(key)] = value
    return out


def kernel_sources(hlo_text: str) -> dict:
    """Kernel name -> "file:line (function)" of the innermost jaxwave frame."""
    lines = hlo_text.splitlines()
    files, functions = _table(lines, "FileNames"), _table(lines, "FunctionNames")
    locations, frames = _table(lines, "FileLocations"), _table(lines, "StackFrames")

    def field(text, key):
        return int(re.search(key + r"=(\d+)", text).group(1))

    def source(frame_id):
        while frame_id:
            frame = frames[frame_id]
            loc = locations[field(frame, "file_location_id")]
            path = files[field(loc, "file_name_id")].strip('"')
            if "/jaxwave/" in path:
                function = functions[field(loc, "function_name_id")].strip('"').split(".")[-1]
                return f"{path.split('/jaxwave/')[-1]}:{field(loc, 'line')} ({function})"
            parent = field(frame, "parent_frame_id")
            frame_id = 0 if parent == frame_id else parent
        return "outside jaxwave"

    named = {}
    for line in lines:
        m = re.match(r"\s*(?:ROOT )?%([\w.\-]+) = .*?stack_frame_id=(\d+)", line)
        if m:
            named[m.group(1)] = source(int(m.group(2)))
    return named


def kernel_times(trace_dir: str) -> tuple[dict, dict]:
    """Total microseconds and call count of every XLA kernel in the trace."""
    path = glob.glob(trace_dir + "/**/*.trace.json.gz", recursive=True)[0]
    trace = json.load(gzip.open(path))
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    total, count = collections.Counter(), collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") == "X" and not name.startswith(("$", "end:", "Thunk", "while", "cond", "Pjit",
                                                         "CommonPjRt")):
            total[name] += e["dur"]
            count[name] += 1
    return total, count


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--friction", type=float, default=0.0)
    parser.add_argument("--records", type=int, default=100, help="records (of 4 steps) in the profiled chunk")
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args()

    column = jw.load_column(args.column)
    base = column.material
    material = base if args.friction == 0 else jw.Material(base.youngs_modulus, base.poisson_ratio, base.density,
                                                            friction=args.friction)
    scene = pulse_scene(column, "P", 1e-3)
    bins = BinSpec(25, column.bed_height, column.group == 0)
    engine = make_engine(scene, material, EngineSpec(1e-6, RECORD_EVERY).with_bins(bins))
    material = material.astype(engine.dtype)
    particles = _particles(engine, scene, bins)
    rows = allocate_neighbors(engine, particles.reference, particles.radius)
    state, _ = engine.init(material, particles, rows, allocate_body_rows(engine, particles.reference))
    jax.block_until_ready(engine.chunk(state, material, particles, n_records=args.records))
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            jax.block_until_ready(engine.chunk(state, material, particles, n_records=args.records))
        total, count = kernel_times(trace_dir)
    sources = kernel_sources(engine.chunk.lower(state, material, particles, n_records=args.records)
                             .compile().as_text())

    n = args.records
    plain, record = n * (RECORD_EVERY - 1), n
    groups = {"plain step": plain, "record step (energies, bins)": record}
    print(f"{args.column}, {scene.n_particles} particles, {'Mindlin mu = %g' % args.friction if args.friction else 'frictionless'}; "
          f"{n * RECORD_EVERY} steps profiled\n")
    for label, calls in groups.items():
        by_line = collections.Counter()
        for kernel, us in total.items():
            if count[kernel] == calls:
                by_line[sources.get(kernel, "outside jaxwave")] += us / calls
        step_us = sum(by_line.values())
        print(f"| {label}: kernels by source line | us per step | share |")
        print("|---|---|---|")
        for line, us in by_line.most_common(args.top):
            print(f"| {line} | {us:.1f} | {us / step_us:.1%} |")
        print(f"| all | {step_us:.1f} | |\n")
    rare = {k: v for k, v in total.items() if count[k] not in groups.values()}
    rebuild_us = sum(rare.values())
    print(f"Neighbour rebuilds and other rare kernels: {rebuild_us / 1e3:.1f} ms in {n * RECORD_EVERY} steps "
          f"({rebuild_us / (n * RECORD_EVERY):.1f} us per step on average)")
    top_rare = collections.Counter({sources.get(k, "outside jaxwave"): 0.0 for k in rare})
    for k, v in rare.items():
        top_rare[sources.get(k, "outside jaxwave")] += v / 1e3
    for line, ms in top_rare.most_common(5):
        print(f"  {ms:.1f} ms  {line}")


if __name__ == "__main__":
    main()

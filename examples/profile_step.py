"""Where a step's time goes: an XLA-level profile of the P-pulse engine,
each compiled kernel charged to the jaxwave source line it came from.

    python examples/profile_step.py [--column seed-1000Pa] [--friction 0 0.5] [--damping 3e6]
                                    [--records 100] [--top 25] [--list-rows]

For each friction coefficient (0: frictionless Hertz, > 0: Mindlin) it runs
one jitted chunk of the 1 mm P-pulse scene (records every 4 steps, 25 bins;
by default the damped physics of ``bench_vs_lammps.py``, viscoelastic
eta_n = 3e6 a m_eff) under ``jax.profiler`` with a Perfetto trace, reads the
time of every XLA kernel (fusion) from the trace, and names each kernel by
the innermost jaxwave line of its root instruction (from the stack frames in
the compiled HLO). Kernels that run once per plain step, once per record
step and at neighbour rebuilds are tabled apart; for each source line the
tables count its kernels and those that read or write an (n_grains, K) row
array (a pass over the grain rows), and the arrays of that shape the step
writes to memory (``--list-rows`` lists those kernels with their outputs).
The profiler adds overhead, so read the shares, not the absolute
microseconds.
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


def kernel_shapes(hlo_text: str) -> dict:
    """Instruction name -> the shapes (text) of its output and of its operands."""
    output, operands = {}, {}
    for line in hlo_text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%([\w.\-]+) = (.*?) [\w\-]+\((.*)", line)
        if m:
            output[m.group(1)] = m.group(2)
            operands[m.group(1)] = re.findall(r"%([\w.\-]+)", m.group(3).split("), ")[0])
    return {name: (shape, " ".join(output.get(o, "") for o in operands[name])) for name, shape in output.items()}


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


def profile_material(column, friction: float, damping: float) -> jw.Material:
    """The column's grains with Coulomb ``friction`` and a viscoelastic dashpot
    eta_n = ``damping`` a m_eff (1/(m s); 0 leaves them undamped)."""
    m = column.material
    dashpot = dict(damping="viscoelastic", damping_coefficient=damping) if damping else {}
    return jw.Material(m.youngs_modulus, m.poisson_ratio, m.density, friction=friction, **dashpot)


def profile(column, name: str, material: jw.Material, n_records: int, top: int, list_rows: bool):
    """Print the per-step kernel tables of one profiled chunk."""
    scene = pulse_scene(column, "P", 1e-3)
    bins = BinSpec(25, column.bed_height, column.group == 0)
    engine = make_engine(scene, material, EngineSpec(1e-6, RECORD_EVERY).with_bins(bins))
    material = material.astype(engine.dtype)
    particles = _particles(engine, scene, bins)
    rows = allocate_neighbors(engine, particles.reference, particles.radius)
    state, _ = engine.init(material, particles, rows, allocate_body_rows(engine, particles.reference))
    jax.block_until_ready(engine.chunk(state, material, particles, n_records=n_records))
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            jax.block_until_ready(engine.chunk(state, material, particles, n_records=n_records))
        total, count = kernel_times(trace_dir)
    hlo = engine.chunk.lower(state, material, particles, n_records=n_records).compile().as_text()
    sources, shapes = kernel_sources(hlo), kernel_shapes(hlo)

    n = n_records
    plain, record = n * (RECORD_EVERY - 1), n
    groups = {"plain step": plain, "record step (energies, bins)": record}
    physics = f"Mindlin mu = {material.friction:g}" if material.friction else "frictionless"
    damping = (f", viscoelastic {material.damping_coefficient:g}" if material.damping else ", undamped")
    print(f"{name}, {scene.n_particles} particles, {physics}{damping}; {n * RECORD_EVERY} steps profiled\n")
    n_rows, width = rows.idx.shape
    row_shape = re.compile(rf"\[(?:{n_rows},{width}|{n_rows * width})(?:,\d+)*\]")   # (n, K, ...) or flattened
    for label, calls in groups.items():
        by_line, kernels, passes = collections.Counter(), collections.Counter(), collections.Counter()
        written, over_rows = 0, []
        for kernel, us in total.items():
            if count[kernel] == calls:
                line = sources.get(kernel, "outside jaxwave")
                output, operands = shapes.get(kernel, ("", ""))
                by_line[line] += us / calls
                kernels[line] += 1
                passes[line] += bool(row_shape.search(output + operands))
                if row_shape.search(output + operands):
                    over_rows.append((us / calls, line, output, len(row_shape.findall(operands))))
                written += len(row_shape.findall(output))
        step_us = sum(by_line.values())
        print(f"| {label}: kernels by source line | us per step | share | kernels | over the rows |")
        print("|---|---|---|---|---|")
        for line, us in by_line.most_common(top):
            print(f"| {line} | {us:.1f} | {us / step_us:.1%} | {kernels[line]} | {passes[line]} |")
        print(f"| all | {step_us:.1f} | | {sum(kernels.values())} | {sum(passes.values())} |\n")
        print(f"{label}: {sum(passes.values())} kernels read or write {rows.idx.shape} row arrays "
              f"(n_grains, K[, 3]); they write {written} such arrays to memory")
        for us, line, output, reads in sorted(over_rows, reverse=True) if list_rows else ():
            print(f"  {us:8.1f} us  {line}  reads {reads} row arrays, writes {output}")
        print()
    rare = {k: v for k, v in total.items() if count[k] not in groups.values()}
    rebuild_us = sum(rare.values())
    print(f"Neighbour rebuilds and other rare kernels: {rebuild_us / 1e3:.1f} ms in {n * RECORD_EVERY} steps "
          f"({rebuild_us / (n * RECORD_EVERY):.1f} us per step on average)")
    top_rare = collections.Counter({sources.get(k, "outside jaxwave"): 0.0 for k in rare})
    for k, v in rare.items():
        top_rare[sources.get(k, "outside jaxwave")] += v / 1e3
    for line, ms in top_rare.most_common(5):
        print(f"  {ms:.1f} ms  {line}")
    print()


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--friction", type=float, nargs="+", default=[0.0, 0.5],
                        help="Coulomb coefficients to profile, one chunk each (0: frictionless)")
    parser.add_argument("--damping", type=float, default=3e6,
                        help="viscoelastic eta_n / (a m_eff) in 1/(m s); 0: undamped")
    parser.add_argument("--records", type=int, default=100, help="records (of 4 steps) in the profiled chunk")
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--list-rows", action="store_true", help="list every kernel that passes over the rows")
    args = parser.parse_args()
    if min(args.friction) < 0:
        raise SystemExit("--friction must be >= 0")
    if args.damping < 0:
        raise SystemExit("--damping must be >= 0 (0: undamped)")
    if args.records < 1:
        raise SystemExit("--records must be >= 1")
    column = jw.load_column(args.column)
    for friction in args.friction:
        material = profile_material(column, friction, args.damping)
        profile(column, args.column, material, args.records, args.top, args.list_rows)


if __name__ == "__main__":
    main()

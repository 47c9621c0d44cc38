"""Engine throughput: particle-steps per second of a frictionless and a
frictional Hertz step on a random dense packing in a periodic column
(0.15 m wide, radii 0.01-0.015 m, packing fraction 0.6, wall at y = 0;
columns larger than the smallest size stack copies of it along y).

    python examples/bench_engine.py [--sizes 1000 4000 16000] [--steps 2000]

Each case times the jitted ``lax.scan`` chunk (records every 4 steps, with
the on-the-fly energies) after one warm-up call, so compilation is not
counted; the compile time is printed beside it.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import jaxwave as jw
from jaxwave.engine.build import EngineSpec, allocate_neighbors, make_engine
from jaxwave.engine.neighbors import neighbor_path
from jaxwave.random_packing import random_packing


def measure(position, radius, precision, friction, steps, seed=0):
    rng = np.random.default_rng(seed)
    mat = jw.Material(2.1e10, 0.25, 3200.0, friction=friction)
    scene = jw.Scene(position, radius, rng.uniform(-0.01, 0.01, position.shape), lateral_width=0.15, wall=True)
    engine = make_engine(scene, mat, EngineSpec(1e-6, record_every=4, precision=precision))
    mat = mat.astype(engine.dtype)
    particles = engine.particles(scene)
    rows = allocate_neighbors(engine, particles.reference, particles.radius)
    state, _ = engine.init(mat, particles, rows, None)
    t0 = time.perf_counter()
    out, _ = engine.chunk(state, mat, particles, n_records=steps // 4)
    jax.block_until_ready(out.position)
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(2):
        t0 = time.perf_counter()
        out, _ = engine.chunk(state, mat, particles, n_records=steps // 4)
        jax.block_until_ready(out.position)
        best = min(best, time.perf_counter() - t0)
    assert not bool(out.contacts.grains.did_overflow)
    return dict(n=len(radius), width=rows.idx.shape[1], path=neighbor_path(rows),
                rate=len(radius) * steps / best, compile_s=compile_s - best)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000, 16000])
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; {args.steps} steps per case\n")
    print("| N | precision | contacts | row width | neighbour path | particle-steps/s | compile s |")
    print("|---|---|---|---|---|---|---|")
    base = min(args.sizes)
    position0, radius0 = random_packing(base, packing_fraction=0.6, seed=0)
    height = position0[:, 1].max() + radius0.max()
    for n in args.sizes:
        # Larger columns stack copies of the base packing along y (no overlaps:
        # the packing lies within [r, H - r]).
        copies = max(1, round(n / base))
        position = np.concatenate([position0 + [0.0, k * height, 0.0] for k in range(copies)])
        radius = np.tile(radius0, copies)
        for friction in (0.0, 0.5):
            for precision in ("f64", "f32"):
                r = measure(position, radius, precision, friction, args.steps)
                kind = "frictionless" if friction == 0 else "Mindlin + rotation"
                print(f"| {r['n']} | {precision} | {kind} | {r['width']} | {r['path']} | "
                      f"{r['rate']:.3g} | {r['compile_s']:.1f} |", flush=True)


if __name__ == "__main__":
    main()

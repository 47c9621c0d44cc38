"""The cost of a derivative of the fitted wave speed against its forward run.

seed-1000Pa (3980 particles), a damped (viscoelastic, c = 3e6 1/(m s)) 1 mm
P pulse, dt = 1 us, bins every 4 steps, f64, the fitted speed over the bins
the pulse reaches. Each case is jitted, run once to compile, then timed
``--repeat`` times interleaved with the others, best kept; the ratios are
against the forward run timed in the same process:

- Mindlin mu = 0.5: forward mode over (ln E, ln mu) (``jax.jacfwd``: one
  pass with a tangent axis of 2) and reverse mode over the whole Material;
- frictionless: forward mode in ln E and reverse mode over the Material.

    python examples/bench_gradients.py [--duration 1e-3] [--repeat 2] [--only mindlin|frictionless]

``JAXWAVE_KERNEL=xla`` runs the same cases on the pure-JAX contact kernel.
The peak memory of a reverse pass is XLA's compiled estimate
(``memory_analysis``: arguments, outputs and temporaries).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxwave as jw
from jaxwave.differentiable import wave_speed_fn
from jaxwave.engine import native

DAMPING, FRICTION, AMPLITUDE = 3e6, 0.5, 1e-3


def material_of(column, friction: float) -> jw.Material:
    m = column.material
    return jw.Material(m.youngs_modulus, m.poisson_ratio, m.density, friction=friction,
                       damping="viscoelastic", damping_coefficient=DAMPING)


def cases(column, friction: float, duration: float) -> dict:
    """{name: (jitted function, argument)} for one contact setting."""
    material = material_of(column, friction)
    f = wave_speed_fn(column, "P", AMPLITUDE, bins="fit", duration=duration, material=material)
    names = ("youngs_modulus", "friction") if friction else ("youngs_modulus",)

    def of_logs(z):   # the inversion's free parameters
        return f(dataclasses.replace(material, **{k: jnp.exp(z[i]) for i, k in enumerate(names)}))

    logs = jnp.log(jnp.asarray([getattr(material, k) for k in names]))
    label = "(ln E, ln mu)" if friction else "ln E"
    return {"forward run": (jax.jit(f), material),
            f"forward mode, {label}": (jax.jit(jax.jacfwd(of_logs)), logs),
            "reverse, whole Material": (jax.jit(jax.grad(f)), material)}


def peak_mib(fn, x) -> float:
    stats = fn.lower(x).compile().memory_analysis()
    if stats is None:
        return float("nan")
    return (stats.argument_size_in_bytes + stats.output_size_in_bytes + stats.temp_size_in_bytes) / 2**20


def timed(table: dict, repeat: int) -> dict:
    for fn, x in table.values():
        jax.block_until_ready(fn(x))
    best = dict.fromkeys(table, np.inf)
    for _ in range(repeat):
        for name, (fn, x) in table.items():
            start = time.perf_counter()
            jax.block_until_ready(fn(x))
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--duration", type=float, default=1e-3, help="pulse duration, s")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--only", choices=("mindlin", "frictionless"), default=None)
    args = parser.parse_args()
    column = jw.load_column(args.column)
    print(f"{args.column}: {column.n_particles} particles, {args.duration * 1e3:g} ms damped 1 mm P pulse, f64; "
          f"{os.cpu_count()} cores; jax {jax.__version__}; contact kernel: "
          f"{'C++' if native.available() else 'XLA'}; best of {args.repeat}\n")
    print("| contacts | case | seconds | x the forward run | peak MiB |")
    print("|---|---|---|---|---|")
    settings = {"mindlin": FRICTION, "frictionless": 0.0}
    for label, friction in settings.items():
        if args.only not in (None, label):
            continue
        table = cases(column, friction, args.duration)
        best = timed(table, args.repeat)
        forward = best["forward run"]
        for name, seconds in best.items():
            memory = peak_mib(*table[name])
            print(f"| {label} | {name} | {seconds:.2f} | {seconds / forward:.2f}x | {memory:.0f} |", flush=True)


if __name__ == "__main__":
    main()

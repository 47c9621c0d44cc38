"""Derivatives of the P-wave speed through a whole pulse on a seed column.

For a 1 mm, 24 kHz P pulse on seed-1000Pa (4000 steps of 1 us): jax.grad of
the wave speed (fitted over the reached bins, soft arrivals: a 1 mm pulse
does not reach bin 7 within 4 ms) with respect to E, nu, rho,
mu, the damping coefficient, the amplitude and the frequency, each checked
against central finite differences of the same simulator; the
dimensionless sensitivities d ln v / d ln theta; and the time and compiled
memory of the gradient against a forward run.

E, nu, rho, A and f are taken on the frictionless, undamped column; mu and
e on the same column with Mindlin friction mu = 0.5 and
restitution-coefficient damping e = 0.9. The relative step is h = 1e-6:
soft arrival times of weak, double-peaked bins curve sharply (measured on
this pulse: central differences at h = 1e-4 are off by up to 87 % in bin 11,
at 1e-5 by 5e-5, at 1e-6 by 2e-5), and stick-slip and opening dashpots make
the frictional speed only piecewise smooth.

    python examples/gradient_check.py [--column seed-1000Pa] [--duration 4e-3] [--bins fit|16,7] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax

import jaxwave as jw
from jaxwave.differentiable import wave_speed_fn


def timed(f, *args):
    start = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    return out, time.perf_counter() - start


def temp_bytes(f, *args) -> float:
    """Bytes of temporaries XLA allocates for jit(f)(*args)."""
    analysis = jax.jit(f).lower(*args).compile().memory_analysis()
    return float(analysis.temp_size_in_bytes + analysis.output_size_in_bytes + analysis.argument_size_in_bytes)


def check(f, material, fields, drive, h):
    """Rows (name, value, AD, FD, relative difference, d ln v / d ln theta)."""
    forward = jax.jit(f)
    v, t_forward = timed(forward, material)
    _, t_forward = timed(forward, material)                      # compiled
    grad_fn = jax.jit(jax.grad(f))
    grad, t_grad_first = timed(grad_fn, material)
    grad, t_grad = timed(grad_fn, material)
    rows = []
    for name in fields:
        value = float(getattr(material, name))
        up = forward(dataclasses.replace(material, **{name: value * (1 + h)}))
        down = forward(dataclasses.replace(material, **{name: value * (1 - h)}))
        rows.append((name, value, float(getattr(grad, name)), float((up - down) / (2 * h * value))))
    for name, value in drive.items():
        def g(x, name=name):
            return f(material, **{name: x})
        exact = float(jax.jit(jax.grad(g))(value))
        fd = float((forward(material, **{name: value * (1 + h)}) - forward(material, **{name: value * (1 - h)}))
                   / (2 * h * value))
        rows.append((name, value, exact, fd))
    return float(v), rows, t_forward, t_grad, temp_bytes(f, material), temp_bytes(jax.grad(f), material)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--amplitude", type=float, default=1e-3)
    parser.add_argument("--duration", type=float, default=4e-3)
    parser.add_argument("--bins", default="fit", help="'fit' or two bins, e.g. 16,7")
    parser.add_argument("--friction-duration", type=float, default=1e-3,
                        help="s of the frictional check (at 4e-3 the FD check does not agree: see README)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    bins = "fit" if args.bins == "fit" else tuple(int(b) for b in args.bins.split(","))
    column = jw.load_column(args.column)
    plain = column.material
    rough = jw.Material(plain.youngs_modulus, plain.poisson_ratio, plain.density, friction=0.5,
                        damping="coeff_restitution", damping_coefficient=0.9)
    report = {}
    print(f"{args.column}: P pulse A = {args.amplitude * 1e3:g} mm, {args.duration * 1e3:g} ms, "
          f"{column.n_particles} particles")
    print(f"{'parameter':>20} {'value':>10} {'AD dv/dθ':>13} {'FD dv/dθ':>13} {'rel. diff':>9} {'dlnv/dlnθ':>9}")
    for label, material, fields, drive, h, duration in [
            ("frictionless", plain, ("youngs_modulus", "poisson_ratio", "density"),
             {"amplitude": args.amplitude, "frequency": 1 / 42e-6}, 1e-6, args.duration),
            ("mu = 0.5, e = 0.9", rough, ("friction", "damping_coefficient"), {}, 1e-6, args.friction_duration)]:
        f = wave_speed_fn(column, "P", args.amplitude, bins=bins, duration=duration, material=material)
        v, rows, t_forward, t_grad, mem_forward, mem_grad = check(f, material, fields, drive, h)
        print(f"  {label}, {duration * 1e3:g} ms: v = {v:.3f} m/s; forward {t_forward:.1f} s, gradient {t_grad:.1f} s "
              f"({t_grad / t_forward:.1f}x); compiled memory forward {mem_forward / 2**20:.0f} MiB, "
              f"gradient {mem_grad / 2**20:.0f} MiB")
        for name, value, exact, fd in rows:
            print(f"{name:>20} {value:10.4g} {exact:13.6g} {fd:13.6g} {abs(fd / exact - 1):9.1e} "
                  f"{exact * value / v:9.4f}")
        report[label] = {"wave_speed": v, "forward_seconds": t_forward, "gradient_seconds": t_grad,
                         "forward_bytes": mem_forward, "gradient_bytes": mem_grad, "h": h,
                         "rows": [dict(zip(("name", "value", "ad", "fd"), r)) for r in rows]}
    if args.json:
        with open(args.json, "w") as out:
            json.dump(report, out, indent=2)


if __name__ == "__main__":
    main()

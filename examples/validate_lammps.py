"""Cross-check a P pulse against LAMMPS (docs/design.md §8, :mod:`jaxwave.lammps`).

Runs the same column and the same P pulse in LAMMPS (``pair_style granular``
``hertz/material``, frictionless or Mindlin, undamped or ``damping
viscoelastic``; a ``wall/gran`` plane at y = 0; the piston moved as one body by ``fix move variable`` with all
three axes given (a NULL axis would let each piston sphere be pushed
sideways by the grains); per-bin translational KE
from ``compute chunk/atom bin/1d`` + ``fix ave/chunk``) and in jaxwave, and
prints the per-bin arrival times side by side, both wave speeds and the
whole bed's kinetic energy (the sum over the bins) record by record.

    pip install lammps mpich
    python examples/validate_lammps.py [COLUMN] [--amplitude 1e-3] [--duration 4e-3] [--friction MU]
                                       [--damping ETA0]

COLUMN: a shipped name (default seed-1000Pa), an .npz, or "chains" (the
analytic Hertz-chain column). --friction MU compares Mindlin friction
(``tangential mindlin NULL 1.0 MU``, rotation on) instead. --damping ETA0
adds the viscoelastic dashpot eta_n = ETA0 a m_eff (1/(m s); jaxwave
``Material(damping="viscoelastic", damping_coefficient=ETA0)``); both codes
take m_eff from each atom's own mass, the piston's spheres (on ``fix move``)
included.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import jaxwave as jw
from jaxwave.column import chain_column
from jaxwave.lammps import compare


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("column", nargs="?", default="seed-1000Pa")
    parser.add_argument("--amplitude", type=float, default=1e-3, help="m")
    parser.add_argument("--period", type=float, default=42e-6, help="s")
    parser.add_argument("--duration", type=float, default=4e-3, help="s")
    parser.add_argument("--friction", type=float, default=0.0, help="Mindlin friction coefficient (0: none)")
    parser.add_argument("--damping", type=float, default=0.0,
                        help="viscoelastic eta_n0, 1/(m s) (0: undamped)")
    parser.add_argument("--json", default=None, help="also write the comparison to this file")
    args = parser.parse_args()
    column = chain_column(1000.0, n_layers=60) if args.column == "chains" else jw.load_column(args.column)
    r = compare(column, args.amplitude, args.period, args.duration, args.friction, args.damping)
    print(f"{args.column}: P pulse A = {args.amplitude:g} m, {'Mindlin mu = %g' % args.friction if args.friction else 'frictionless'}, "
          f"{'viscoelastic eta_n0 = %g 1/(m s)' % args.damping if args.damping else 'undamped'}, "
          f"{r['n_particles']} particles")
    print(f"{'bin':>4} {'LAMMPS (us)':>12} {'jaxwave (us)':>13} {'rel. diff':>10} {'peak KE ratio':>14}")
    for b in range(len(r["arrival_lammps"]) - 1, -1, -1):
        tl, tj = r["arrival_lammps"][b], r["arrival_jaxwave"][b]
        rel = (tj - tl) / tl if np.isfinite(tl) and np.isfinite(tj) else np.nan
        ratio = r["peak_ke_jaxwave"][b] / r["peak_ke_lammps"][b] if r["peak_ke_lammps"][b] > 0 else np.nan
        print(f"{b + 1:4d} {tl * 1e6:12.1f} {tj * 1e6:13.1f} {rel:10.2e} {ratio:14.6f}")
    print(f"wave speed bins 16-7: LAMMPS {r['speed_lammps']:.2f} m/s, jaxwave {r['speed_jaxwave']:.2f} m/s")
    print(f"wave speed fit:       LAMMPS {r['fit_lammps']:.2f} m/s, jaxwave {r['fit_jaxwave']:.2f} m/s")
    first = int(np.argmax(r["time"] > 0))
    print(f"bed KE at {r['time'][first] * 1e6:.0f} us: jaxwave / LAMMPS = "
          f"{r['bed_ke_jaxwave'][first] / r['bed_ke_lammps'][first]:.4f}; largest |difference| over "
          f"{len(r['time'])} records: {r['bed_ke_error']:.2e} of the peak")
    print(f"run time: LAMMPS {r['seconds_lammps']:.2f} s, jaxwave {r['seconds_jaxwave']:.2f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                               for k, v in r.items()}, indent=2))


if __name__ == "__main__":
    main()

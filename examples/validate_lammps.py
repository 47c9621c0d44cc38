"""Cross-check a P pulse against LAMMPS (docs/design.md §8).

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
import ctypes
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import jaxwave as jw
from jaxwave.column import chain_column
from jaxwave.io import write_lammps_data
from jaxwave.wavespeed import arrival_times, speed_between, speed_fit


def load_lammps():
    """Import the PyPI ``lammps`` module, loading the ``mpich`` wheel's libmpi first."""
    for lib in Path(sys.prefix, "lib").glob("libmpi.so.12*"):
        ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
        break
    from lammps import lammps
    return lammps


def lammps_pulse(column, amplitude, period, duration, dt=1e-6, record_every=4, n_bins=25, friction=0.0,
                 damping=0.0, threads=1, workdir=None):
    """Per-bin translational (+ rotational) KE (T, n_bins) J and times (T,) s
    of a LAMMPS P pulse, with the wall seconds of the run."""
    work = Path(workdir or tempfile.mkdtemp(prefix="jaxwave-lammps-"))
    m = column.material
    e, nu = float(m.youngs_modulus), float(m.poisson_ratio)
    tangential = (f"tangential mindlin NULL 1.0 {friction}" if friction > 0
                  else "tangential linear_nohistory 0.0 0.0")
    model = f"hertz/material {e!r} {float(damping)!r} {nu!r} {tangential} damping viscoelastic"
    (times, energy), seconds = run_pulse_deck(column, f"pair_style granular\npair_coeff * * {model}",
                                              f"granular {model}", float(amplitude), float(period), duration, dt,
                                              record_every, n_bins, work, threads)
    return (times, energy), seconds, work


def run_pulse_deck(column, pair: str, wall: str, amplitude: float, period: float, duration: float, dt: float,
                   record_every: int, n_bins: int, work: Path, threads: int = 1):
    """Run the P pulse in LAMMPS on ``column`` (written to ``work``) with the
    pair commands ``pair`` and the wall model ``wall``: ((times, bin KE), wall
    seconds of the run)."""
    data = write_lammps_data(column, work / "column.data")
    height = float(column.bed_height)
    n_steps = int(round(duration / dt / record_every)) * record_every
    args = ["-log", str(work / "log.lammps"), "-screen", "none"]
    if threads > 1:
        args += ["-sf", "omp", "-pk", "omp", str(threads)]
    lmp = load_lammps()(cmdargs=args)
    lmp.commands_string(f"""
units si
atom_style sphere
atom_modify map array
boundary p f p
comm_modify vel yes
read_data {data}
group bed type 1
group piston type 2
{pair}
neighbor {float(0.2 * column.radius[column.group == 0].max())!r} bin
neigh_modify delay 0 every 1 check yes exclude type 2 2
timestep {dt!r}
fix wall bed wall/gran {wall} yplane 0.0 NULL
fix integrate bed nve/sphere
variable dy equal "(time*{1 / period!r} < 1) * (-{amplitude!r}*sin(2*PI*time/{period!r}))"
variable vy equal "(time*{1 / period!r} < 1) * (-{amplitude!r}*2*PI/{period!r}*cos(2*PI*time/{period!r}))"
variable zero equal 0.0
fix drive piston move variable v_zero v_dy v_zero v_zero v_vy v_zero
compute bins bed chunk/atom bin/1d y 0.0 {height / n_bins!r} bound y 0.0 {height!r} discard no units box
compute ke bed ke/atom
compute rke bed erotate/sphere/atom
fix perbin bed ave/chunk {record_every} 1 {record_every} bins c_ke c_rke norm none file {work / 'bins.txt'}
thermo 1000
""")
    start = time.perf_counter()
    lmp.command(f"run {n_steps}")
    seconds = time.perf_counter() - start
    lmp.close()
    return read_ave_chunk(work / "bins.txt", n_bins, dt), seconds


def read_ave_chunk(path, n_bins, dt):
    """(times (T,), KE (T, n_bins)) from a ``fix ave/chunk ... norm none``
    file: per bin, the sums of c_ke and c_rke over its atoms."""
    steps, rows, block = [], [], None
    for line in Path(path).read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        words = line.split()
        if len(words) == 3:                  # "step n_chunks total_count"
            steps.append(int(words[0]))
            block = np.zeros(n_bins)
            rows.append(block)
        else:                                # "chunk coord count ke rke"
            chunk, ke, rke = int(words[0]), float(words[3]), float(words[4])
            block[chunk - 1] = ke + rke
    return np.asarray(steps) * dt, np.asarray(rows)


def pulse_material(column, friction=0.0, damping=0.0):
    """The column's material with Mindlin ``friction`` and viscoelastic ``damping`` (1/(m s)) if > 0."""
    m = column.material
    options = dict(friction=friction) if friction > 0 else {}
    if damping > 0:
        options.update(damping="viscoelastic", damping_coefficient=damping)
    return jw.Material(m.youngs_modulus, m.poisson_ratio, m.density, **options)


def compare(column, amplitude, period, duration, friction=0.0, damping=0.0, threads=1):
    """Both runs; the per-bin table, the speeds and the whole-bed KE, as a dict."""
    material = pulse_material(column, friction, damping)
    (t_l, ke_l), lammps_seconds, work = lammps_pulse(column, amplitude, period, duration, friction=friction,
                                                     damping=damping, threads=threads)
    ours = jw.pulse(column, "P", amplitude, period=period, duration=duration, material=material)
    ke_j = ours.bin_kinetic_energy
    a_l, a_j = np.asarray(arrival_times(t_l, ke_l)), ours.arrival_times()
    h = column.bed_height
    common, in_l, in_j = np.intersect1d(np.round(t_l / 1e-9), np.round(ours.time / 1e-9), return_indices=True)
    bed_l, bed_j = ke_l[in_l].sum(1), ke_j[in_j].sum(1)
    return {"arrival_lammps": a_l, "arrival_jaxwave": a_j,
            "speed_lammps": float(speed_between(a_l, h)), "speed_jaxwave": ours.wave_speed(),
            "fit_lammps": float(speed_fit(a_l, h)), "fit_jaxwave": ours.wave_speed_fit(),
            "peak_ke_lammps": ke_l.max(0), "peak_ke_jaxwave": ke_j.max(0),
            "time": common * 1e-9, "bed_ke_lammps": bed_l, "bed_ke_jaxwave": bed_j,
            "bed_ke_error": float(np.max(np.abs(bed_j - bed_l)) / bed_l.max()),
            "seconds_lammps": lammps_seconds, "seconds_jaxwave": ours.wall_seconds,
            "n_particles": column.n_particles, "workdir": str(work)}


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

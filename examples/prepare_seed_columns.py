"""Regenerate the shipped seed columns (jaxwave/data/seed-*.npz).

The paper's full-size column (0.15 x 0.15 m, bed about 1.82 m, radii uniform
in [0.01, 0.015] m, LL chondrite, seed 0) is settled once and compressed to
50 kPa; each lower pressure starts from the previous column. Resumable: the
checkpoints live in --work (rerun the same command after an interruption).

    python examples/prepare_seed_columns.py [--seed K] [--out jaxwave/data] [--work seed-work] [--low]

--low also prepares the 0.1 Pa column (from the 100 Pa one). --seed K > 0
prepares ensemble member K (files ``seed-<P>Pa-<K>.npz``, see
:func:`jaxwave.load_ensemble`): an independent packing, its own bed and settling.
"""

import argparse
import time
from pathlib import Path

from jaxwave.io import read_column, save_column
from jaxwave.prepare import prepare_column
from jaxwave.io import SEED_PRESSURES, load_column, seed_name


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "jaxwave" / "data")
    parser.add_argument("--work", type=Path, default=Path("seed-work"))
    parser.add_argument("--height", type=float, default=1.82, help="m (a smaller bed for a quick try)")
    parser.add_argument("--low", action="store_true", help="also the 0.1 Pa column")
    parser.add_argument("--seed", type=int, default=0, help="the packing's seed (0: the shipped member 0)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    args.work.mkdir(parents=True, exist_ok=True)
    pressures = list(SEED_PRESSURES) + ([0.1] if args.low else [])
    # Members k > 0 keep member 0's grain count, so an ensemble runs as one batch.
    n_grains = None if args.seed == 0 else load_column(seed_name(SEED_PRESSURES[0])).n_grains
    previous = None
    rows = []
    for pressure in pressures:
        path = args.out / f"{seed_name(pressure, args.seed)}.npz"
        if path.exists():
            column = read_column(path)
            print(f"{path.name}: already prepared ({column.info.get('seconds')} s)")
        else:
            start = time.perf_counter()
            column = prepare_column(pressure, height=args.height, seed=args.seed, start=previous, n_grains=n_grains,
                                    checkpoint=args.work / f"{seed_name(pressure, args.seed)}.ckpt.npz")
            save_column(column, path)
            print(f"{path.name}: {time.perf_counter() - start:.0f} s this call")
        previous = column
        rows.append(column)
    print(f"\n{'P_c (Pa)':>9} {'N':>6} {'phi':>6} {'wall/P_c':>9} {'piston/P_c':>10} {'Z':>5} "
          f"{'residual':>9} {'seconds':>8}")
    for c in rows:
        print(f"{c.confining_pressure:9g} {c.n_particles:6d} {c.packing_fraction:6.4f} "
              f"{c.wall_pressure / c.confining_pressure:9.4f} {c.piston_pressure / c.confining_pressure:10.4f} "
              f"{c.coordination:5.2f} {c.residual_force:9.1e} {c.info.get('seconds')!s:>8}")


if __name__ == "__main__":
    main()

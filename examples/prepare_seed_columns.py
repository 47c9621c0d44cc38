"""Regenerate the shipped seed columns (jaxwave/data/seed-*Pa.npz).

    python examples/prepare_seed_columns.py [--pressures 100 1000 10000 50000] [--out jaxwave/data]

Full paper size (0.15 x 0.15 m cross-section, ~1.82 m bed, radii uniform in
0.01-0.015 m, LL chondrite, seed 0). The settled bed is the same for every
pressure, so it is settled once (checkpointed in --out/settle-seed0.ckpt.npz)
and each compression starts from it. Prints how long each column took.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from jaxwave.io import save_column
from jaxwave.prepare import prepare_column


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pressures", type=float, nargs="+", default=[100.0, 1000.0, 10000.0, 50000.0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "jaxwave" / "data")
    parser.add_argument("--height", type=float, default=1.82)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = args.out / "checkpoints"
    ckpt_dir.mkdir(exist_ok=True)
    print(f"| P_c (Pa) | grains | packing fraction | wall (Pa) | piston (Pa) | coordination | residual | seconds |")
    print(f"|---|---|---|---|---|---|---|---|")
    for pressure in args.pressures:
        start = time.perf_counter()
        column = prepare_column(pressure, height=args.height, seed=0,
                                checkpoint=ckpt_dir / f"seed-{pressure:g}Pa.ckpt.npz")
        name = f"seed-{pressure:g}Pa"
        save_column(column, args.out / f"{name}.npz")
        print(f"| {pressure:g} | {column.n_grains} | {column.packing_fraction:.4f} | {column.wall_pressure:.5g} | "
              f"{column.piston_pressure:.5g} | {column.coordination:.3f} | {column.residual_force:.2e} | "
              f"{time.perf_counter() - start:.0f} (total {column.info['seconds']:.0f}) |", flush=True)
    shutil.rmtree(ckpt_dir)


if __name__ == "__main__":
    main()

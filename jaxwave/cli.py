"""The ``jaxwave`` command: demo, prepare, info, pulse, sweep, study, compression, fit,
repair, and the commands other packages register under the ``jaxwave.commands`` entry
point group (``inverse`` adds ``invert``): each entry point is a function
``add(subparsers)`` that adds its parser and sets ``handler=`` on it."""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
import warnings
from importlib.metadata import entry_points
from pathlib import Path

from .starting import command_starting
from .pulse_spec import PULSE_METHODS
from .wavespeed import METHODS

# A value that starts like a number (-1e-3, -.5, -2): never an option name.
NEGATIVE_NUMBER = re.compile(r"^-\.?\d")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``jaxwave CMD: error: argument --x: ...``, exit 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _choices(*allowed):
    """An argparse type: a comma-separated list of ``allowed`` values."""
    def parse(text):
        items = [item.strip() for item in text.split(",")]
        bad = [item for item in items if item not in allowed]
        if bad:
            raise argparse.ArgumentTypeError(f"invalid choice {bad[0]!r} (choose from {', '.join(allowed)})")
        return items
    return parse


def _numbers(text):
    """An argparse type: a comma-separated list of finite numbers > 0."""
    return [positive(float)(item) for item in text.split(",")]


def positive(kind):
    """An argparse type: a number of ``kind`` (int or float) > 0."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {text!r}") from None
        if not 0 < value < float("inf"):
            valid = "an integer >= 1" if kind is int else "> 0 and finite"
            raise argparse.ArgumentTypeError(f"must be {valid}, got {text.strip()}")
        return value
    parse.__name__ = f"positive {kind.__name__}"
    return parse


def _joined_negatives(argv):
    """``--opt -1e-3`` as ``--opt=-1e-3`` (argparse takes "-1e-3" for an option)."""
    out = []
    for token in argv:
        if out and NEGATIVE_NUMBER.match(token) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def _one_line(error, parser) -> str:
    """An error's message, led by the option it is about (``argument --record-every: record_every ...``)."""
    message = str(error).splitlines()[0] if str(error) else type(error).__name__
    word = re.match(r"[a-z_]+", message)
    if word:
        for action in parser._actions:
            if action.option_strings and action.dest in (word.group(), word.group() + "s"):
                return f"argument {action.option_strings[0]}: {message}"
    return message


def _prepare(args):
    from .column import RADII
    from .io import save_column
    from .prepare import prepare_column
    from .checks import writable_file
    writable_file(args.out, "--out")
    r_min, r_max = args.r_min if args.r_min else RADII[0], args.r_max if args.r_max else RADII[1]
    column = prepare_column(args.pressure, height=args.height, radii=args.radii, r_min=r_min, r_max=r_max,
                            fraction=args.fraction, seed=args.seed, checkpoint=args.checkpoint)
    save_column(column, args.out)
    print(column.summary())
    print(f"written to {args.out}")


def _load(args):
    """The column of ``args.column`` (a LAMMPS data file: ``--piston-type``, ``--confining-pressure``)."""
    from .io import load_column
    return load_column(args.column, piston_type=args.piston_type, confining_pressure=args.confining_pressure)


def _info(args):
    print(_load(args).summary())


def _pulse(args):
    from .checks import output_folder, writable_file
    from .pulse import pulse
    from .io import load_ensemble
    if args.json not in (None, "-"):
        writable_file(args.json, "--json")
    if args.plots:
        output_folder(args.plots, "--plots")
    column = _load(args) if args.ensemble is None else load_ensemble(args.column, args.ensemble or None)
    res = pulse(column, kind=args.kind, amplitude=args.amplitude, period=args.period, duration=args.duration,
                dt=args.dt, record_every=args.record_every, n_periods=args.n_periods, precision=args.precision,
                progress=True, binning=args.binning, subtract_control=args.subtract_control, method=args.method)
    summary = dict(column=str(args.column), **res.summary())
    text = json.dumps(summary, indent=2)
    if args.json == "-":
        print(text)
    elif args.json:
        Path(args.json).write_text(text + "\n")
    members = res.members if args.ensemble is not None else (res,)
    if args.plots:
        _pulse_plots(members, Path(args.plots), args.kind)
    if args.json != "-":
        print(_pulse_line(args, summary, members), file=sys.stderr)
    for warning in sorted({w for member in members for w in member.warnings}):
        print(f"warning: {warning}", file=sys.stderr)


def _pulse_plots(members, out: Path, kind: str):
    from .plot import plot_energies, plot_envelopes
    plot_energies(members[0], out / f"energies-{kind}.png")
    plot_envelopes(list(members), out / f"envelopes-{kind}.png")


def _pulse_line(args, summary: dict, members) -> str:
    """One line on the pulse: its speeds (ensemble: mean +- standard error over the members) and time."""
    def speed(key):
        value, error = summary[key], summary.get(f"{key}_error")
        return f"{value:.5g} +- {error:.2g}" if value is not None and error is not None else str(value)

    over = f" (mean +- standard error over {len(members)} packings)" if args.ensemble is not None else ""
    seconds = sum(m.wall_seconds for m in members)
    return (f"{args.kind} pulse, A = {args.amplitude:g}: wave speed {speed('wave_speed')} m/s (bins 16-7), "
            f"fit {speed('wave_speed_fit')} m/s{over}; {seconds:.1f} s")


def _columns_at(pressures, out: Path) -> list:
    """Shipped seed columns at these pressures; others are prepared (once,
    cached in ``out``) by re-compressing the nearest higher seed."""
    from .io import save_column
    from .prepare import prepare_column
    from .io import SEED_PRESSURES, load_column, seed_name, shipped_columns
    columns = []
    for p in pressures:
        if seed_name(p) in shipped_columns():
            columns.append(seed_name(p))
            continue
        path = out / f"column-{p:g}Pa.npz"
        if not path.exists():
            higher = [q for q in SEED_PRESSURES if q >= p]
            start = load_column(seed_name(min(higher) if higher else max(SEED_PRESSURES)))
            save_column(prepare_column(p, start=start, checkpoint=out / f"column-{p:g}Pa.ckpt.npz"), path)
        columns.append(str(path))
    return columns


def _sweep(args):
    from .checks import output_folder
    from .sweep import sweep
    output_folder(args.out)
    table = args.out / "sweep.csv"
    columns = _columns_at(args.pressures, args.out) if args.pressures else args.columns.split(",")
    with _cluster(args) as client:
        rows = sweep(columns, args.amplitudes, args.kinds, table=table, batch_size=args.batch_size,
                     duration=args.duration, dt=args.dt, precision=args.precision, ensemble=_ensemble_size(args),
                     binning=args.binning, subtract_control=args.subtract_control, method=args.method,
                     client=client)
    print(f"{len(rows)} pulses in {table}")
    if args.ensemble is not None:
        from .sweep import ensemble_table, write_ensemble_table
        write_ensemble_table(args.out / "sweep-ensemble.csv", ensemble_table(rows))
        print(f"ensemble means and standard errors in {args.out / 'sweep-ensemble.csv'}")


@contextlib.contextmanager
def _cluster(args):
    """The Dask client of ``--scheduler`` or ``--workers`` (None without them)."""
    if args.scheduler is None and args.workers is None:
        yield None
        return
    try:
        from .cluster import SchedulerLost, connect, distributed_module
        distributed_module()
    except ModuleNotFoundError as error:
        raise RuntimeError(str(error)) from None
    with connect(args.scheduler, args.workers) as client:
        info = client.scheduler_info()
        print(f"running on the {len(info['workers'])} worker(s) of the Dask scheduler {info['address']}",
              file=sys.stderr)
        try:
            yield client
        except SchedulerLost as lost:
            raise RuntimeError(f"lost the Dask scheduler {lost.address} mid-run: {interrupted_line(args)}") from None


def _cluster_options(parser):
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help="run every pulse as a task on the Dask cluster of this scheduler (pip install "
                            "'jaxwave[dask]')")
    where.add_argument("--workers", type=positive(int), default=None, metavar="N",
                       help="run every pulse as a task on a local Dask cluster of N worker processes, one "
                            "thread each")


def _ensemble_size(args) -> bool | int:
    """``--ensemble`` as sweep's ``ensemble=``: False, True (every member) or a count."""
    return False if args.ensemble is None else (args.ensemble or True)


def _compression(args):
    from .checks import output_folder
    from .compression import compression_study, report
    output_folder(args.out)
    rows = compression_study(args.columns.split(","), args.speeds,
                             table=args.out / "compression.csv", dt=args.dt, precision=args.precision)
    summary = report(rows, args.out)
    (args.out / "compression.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {args.out / 'compression.csv'}, compression.json and fig2-compression.png")


def _repair(args):
    from .tables import repair
    print(repair(args.table).report(args.table))


def _fit(args):
    from .powerlaw import fit_table
    result = fit_table(args.table, by=args.by, pressure_key=args.pressure, speed_key=args.speed,
                       shared_exponent=args.shared, speed_err_key=args.speed_err)
    text = json.dumps(result, indent=2)
    if args.json == "-":
        print(text)
    else:
        if args.json:
            Path(args.json).write_text(text + "\n")
        fits = result["fit"]
        groups = fits.get("fits", {"all": fits}) if isinstance(fits, dict) else {"all": fits}
        for name, f in groups.items():
            print(f"{name}: v = {f['a']:.4g} (+- {f['a_err']:.2g}) m/s x P^{f['b']:.4f} (+- {f['b_err']:.2g}), "
                  f"n = {f['n']}")


def _column_file_options(parser):
    parser.add_argument("--piston-type", type=int, default=2, help="LAMMPS data file: the piston's atom type")
    parser.add_argument("--confining-pressure", type=float, default=None,
                        help="LAMMPS data file: P_c, Pa (default: the measured piston pressure)")


def _measurement_options(parser):
    parser.add_argument("--binning", choices=("eulerian", "lagrangian"), default="eulerian",
                        help="grains count in the bin of their current centre (eulerian, the paper's) "
                             "or of their centre at t = 0 (lagrangian)")
    parser.add_argument("--subtract-control", action="store_true",
                        help="measure v - v_control per grain against the same column undriven "
                             "(run in the same batched program)")
    parser.add_argument("--method", choices=METHODS, default=None,
                        help="how arrivals are timed (default: peak KE; front for a compression); momentum: "
                             "the leading lobe of each bin's mean velocity along the drive")
    parser.add_argument("--ensemble", type=positive(int), nargs="?", const=0, default=None, metavar="N",
                        help="the same pulses on the column's shipped ensemble of independent packings "
                             "(its first N members; all without N): means and standard errors")


def _table_kept(table) -> str:
    return f"the pulses finished so far are kept in {table}; run the same command again to resume"


def _prepare_interrupted(args) -> str:
    if args.checkpoint:
        return f"the preparation is kept in {args.checkpoint}; run the same command again to resume"
    return "nothing was kept: give --checkpoint FILE to make a preparation resumable"


def _add_demo(sub):
    demo = sub.add_parser("demo", help="the paper in miniature on the shipped columns (Figs. 2-7, table, fits)")
    demo.add_argument("--out", type=Path, default=Path("jaxwave-demo"), help="output folder")
    demo.set_defaults(handler=_demo, interrupted=lambda args: f"the files written so far are in {args.out}; run the "
                                                             "same command again to redo it")


def _demo(args):
    from .demo import main as demo_main
    demo_main(args.out)


def _add_prepare(sub):
    prep = sub.add_parser("prepare", help="prepare a column at a confining pressure (paper §2.1)")
    prep.add_argument("--pressure", type=positive(float), required=True, help="confining pressure P_c, Pa (0.1-1e6)")
    prep.add_argument("--seed", type=int, default=0)
    prep.add_argument("--height", type=positive(float), default=1.82, help="packed bed height, m (sets N)")
    prep.add_argument("--radii", choices=("uniform", "mono", "bi"), default="uniform")
    prep.add_argument("--r-min", type=positive(float), default=None, help="m (default 0.01)")
    prep.add_argument("--r-max", type=positive(float), default=None, help="m (default 0.015)")
    prep.add_argument("--fraction", type=float, default=0.5, help="bidisperse: number fraction of r_min")
    prep.add_argument("--checkpoint", type=Path, default=None, help="resume file (.npz)")
    prep.add_argument("--out", type=Path, required=True, help="column file (.npz)")
    prep.set_defaults(handler=_prepare, interrupted=_prepare_interrupted)


def _add_info(sub):
    info = sub.add_parser("info", help="print a column's summary")
    info.add_argument("column", help="shipped name (e.g. seed-1000Pa), .npz or LAMMPS data file")
    _column_file_options(info)
    info.set_defaults(handler=_info)


def _add_pulse(sub):
    pul = sub.add_parser("pulse", help="send a P or S pulse (or a constant-speed compression) into a column")
    pul.add_argument("column", help="shipped name (e.g. seed-1000Pa), .npz or LAMMPS data file")
    pul.add_argument("--kind", choices=("P", "S", "compression"), default="P")
    pul.add_argument("--amplitude", type=positive(float), default=1e-3, help="m (piston speed m/s for compression)")
    pul.add_argument("--period", type=positive(float), default=42e-6, help="s")
    pul.add_argument("--n-periods", type=positive(int), default=1, help="> 1: a continuous sine input")
    pul.add_argument("--duration", type=positive(float), default=4e-3, help="s")
    pul.add_argument("--dt", type=positive(float), default=1e-6, help="s")
    pul.add_argument("--record-every", type=positive(int), default=4)
    pul.add_argument("--precision", choices=("f64", "f32"), default="f64")
    pul.add_argument("--json", default=None, help="write the result as JSON to FILE, or '-' for stdout")
    pul.add_argument("--plots", default=None, help="folder for the energy and envelope figures")
    _column_file_options(pul)
    _measurement_options(pul)
    pul.set_defaults(handler=_pulse)


def _add_sweep(sub):
    swp = sub.add_parser("sweep", help="every (column, amplitude, kind) pulse, batched, into OUT/sweep.csv")
    swp.add_argument("--pressures", type=_numbers, default=None,
                     help="P_c values, Pa, comma-separated (shipped seeds, or prepared from the next higher one)")
    swp.add_argument("--columns", default="seed-100Pa,seed-1000Pa,seed-10000Pa,seed-50000Pa",
                     help="comma-separated shipped names or files (when --pressures is not given)")
    swp.add_argument("--amplitudes", type=_numbers, default="1e-5,5e-5,1e-4,5e-4,1e-3,2e-3,5e-3,1e-2",
                     help="m, comma-separated")
    swp.add_argument("--kinds", type=_choices("P", "S", "compression"), default="P,S",
                     help="comma-separated: P, S, compression")
    swp.add_argument("--duration", type=positive(float), default=8e-3, help="s")
    swp.add_argument("--dt", type=positive(float), default=1e-6, help="s")
    swp.add_argument("--precision", choices=("f64", "f32"), default="f64")
    swp.add_argument("--batch-size", type=positive(int), default=None,
                     help="pulses per batched program (default 1 on CPU, where it is faster; 16 on accelerators)")
    swp.add_argument("--out", type=Path, default=Path("jaxwave-sweep"))
    _measurement_options(swp)
    _cluster_options(swp)
    swp.set_defaults(handler=_sweep, interrupted=lambda args: _table_kept(args.out / "sweep.csv"))


def _add_study(sub):
    stu = sub.add_parser("study", help="the reference study's grid on ensembles, frictionless and with Mindlin "
                                       "friction: tables, Figs. 4, 5, 7, fits and verdicts in OUT (resumable)")
    stu.add_argument("--out", type=Path, required=True, help="output folder (rerun to resume)")
    stu.add_argument("--pressures", type=_numbers, default="100,1000,10000,50000", help="P_c, Pa (shipped seeds)")
    stu.add_argument("--amplitudes", type=_numbers, default="1e-5,5e-5,1e-4,5e-4,1e-3,2e-3,5e-3,1e-2",
                     help="m, comma-separated")
    stu.add_argument("--kinds", type=_choices("P", "S"), default="P,S")
    stu.add_argument("--frictions", type=_choices("frictionless", "mindlin"), default="frictionless,mindlin")
    stu.add_argument("--ensemble", type=positive(int), default=None, metavar="N",
                     help="the first N packings of each pressure (default: all shipped)")
    stu.add_argument("--duration", type=positive(float), default=None,
                     help="s, for every pulse (default: per amplitude, jaxwave.study.DURATIONS)")
    stu.add_argument("--weak-method", choices=PULSE_METHODS, default="momentum",
                     help="how the control-subtracted weak pulses are timed (default: momentum, their coherent "
                          "motion; peak: the largest KE of their difference motion)")
    _cluster_options(stu)
    stu.set_defaults(handler=_study, interrupted=lambda args: _table_kept(args.out / "<setting>" / "sweep.csv"))


def _study(args):
    from .claims import format_claims
    from .study import study
    with _cluster(args) as client:
        results = study(args.out, pressures=args.pressures, amplitudes=args.amplitudes, kinds=args.kinds,
                        frictions=args.frictions, ensemble=args.ensemble or True, duration=args.duration,
                        weak_method=args.weak_method, client=client)
    for label, result in results.items():
        print(f"{label}:\n{format_claims(result['claims'])}")
    print(f"wrote {args.out}/<setting>/(sweep.csv, ensemble.csv, fits.json, claims.json, figures) and claims.md")


def _add_compression(sub):
    com = sub.add_parser("compression", help="constant-velocity compression fronts vs P_c (paper Fig. 2)")
    com.add_argument("--columns", default="seed-0.1Pa,seed-100Pa,seed-1000Pa,seed-10000Pa,seed-50000Pa",
                     help="comma-separated shipped names or files")
    com.add_argument("--speeds", type=_numbers, default="0.1,1,10", help="piston speeds u, m/s, comma-separated")
    com.add_argument("--dt", type=positive(float), default=1e-6, help="s")
    com.add_argument("--precision", choices=("f64", "f32"), default="f64")
    com.add_argument("--out", type=Path, default=Path("jaxwave-compression"))
    com.set_defaults(handler=_compression, interrupted=lambda args: _table_kept(args.out / "compression.csv"))


def _add_fit(sub):
    fit = sub.add_parser("fit", help="fit v = a P^b to a sweep table")
    fit.add_argument("table", help="CSV with kind, stable_pressure, wave_speed columns")
    fit.add_argument("--by", default=None, help="fit each value of this column separately (e.g. kind), or each "
                                                "combination of several, comma-separated (kind,duration)")
    fit.add_argument("--pressure", default="stable_pressure", help="pressure column")
    fit.add_argument("--speed", default="wave_speed_fit", help="speed column")
    fit.add_argument("--shared", action="store_true", help="with --by: also one exponent shared by all")
    fit.add_argument("--speed-err", default=None,
                     help="column of the speeds' standard errors, m/s (an ensemble table's wave_speed_fit_error): "
                          "weights, and the fit's errors follow from them")
    fit.add_argument("--json", default=None, help="write the fit as JSON to FILE, or '-' for stdout")
    fit.set_defaults(handler=_fit)


def _add_repair(sub):
    rep = sub.add_parser("repair", help="mend a table so that a sweep resumes it: keep the first row of each "
                                        "pulse held more than once, drop a torn last line, remove the rows "
                                        "that lack a result column")
    rep.add_argument("table", type=Path, help="a sweep (or ensemble) table, CSV")
    rep.set_defaults(handler=_repair, interrupted=lambda args: f"{args.table} is unchanged (replaced in one step)")


COMMANDS = (_add_demo, _add_prepare, _add_info, _add_pulse, _add_sweep, _add_study, _add_compression, _add_fit,
            _add_repair)


def build_parser():
    """The ``jaxwave`` parser and its subparsers: the commands above, then the registered ones."""
    parser = _Parser(prog="jaxwave", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    for entry in sorted(entry_points(group="jaxwave.commands"), key=lambda e: e.name):
        entry.load()(sub)
    return parser, sub


def interrupted_line(args) -> str:
    """What an interrupted command kept and how to resume it (its ``interrupted`` default, if any)."""
    said = getattr(args, "interrupted", None)
    return said(args) if said else "nothing was kept; run the command again"


def main(argv=None):
    with command_starting(command=True):
        parser, sub = build_parser()
        args = parser.parse_args(_joined_negatives(sys.argv[1:] if argv is None else list(argv)))
    command = sub.choices[args.command]
    with warnings.catch_warnings():
        warnings.showwarning = lambda message, *_: print(f"{command.prog}: warning: {message}", file=sys.stderr)
        try:
            args.handler(args)
        except KeyboardInterrupt:                   # Ctrl-C: one line, exit 130
            command.exit(130, f"\n{command.prog}: interrupted: {interrupted_line(args)}\n")
        except (ValueError, OSError) as error:      # input errors: one line, exit 2
            command.exit(2, f"{command.prog}: error: {_one_line(error, command)}\n")
        except RuntimeError as error:               # SimulationError, PreparationInterrupted: one line, exit 1
            command.exit(1, f"{command.prog}: error: {_one_line(error, command)}\n")


if __name__ == "__main__":
    main()

"""The command line: ``embolus run`` and friends, thin over the API.

``main(argv)`` returns the exit status, so it can be tested in-process. Bad input gets one
line on stderr that names the parameter, the value and what is allowed, and status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib

from ._version import __version__
from .scenario import Scenario, check_name
from .validation import InvalidType, InvalidValue

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the command line: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message):
        # our converters already name the flag: drop argparse's "argument --x: " prefix
        if message.startswith("argument ") and ": --" in message:
            message = message.split(": ", 1)[1]
        raise UsageError(message)


def _number(kind, flag):
    def convert(text):
        try:
            value = kind(text)
        except ValueError:
            what = "a whole number" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"{flag} = {text!r}: must be {what}") from None
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{flag} = {text!r}: must be a finite number")
        return value

    convert.__name__ = kind.__name__
    return convert


def _thresholds(text):
    try:
        values = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--thresholds = {text!r}: must be minutes separated by commas, e.g. 10,60,120") from None
    if not values:
        raise argparse.ArgumentTypeError(f"--thresholds = {text!r}: must name at least one duration in min")
    return values


def _up(text):
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(map(math.isfinite, values)):
        raise argparse.ArgumentTypeError(f"--up = {text!r}: must be three numbers x,y,z, e.g. 0,0,1")
    return values


# flag, Scenario field, type, metavar, help
SCENARIO_OPTIONS = [
    ("--levels", "levels", int, "N", "levels of the symmetric tree (18)"),
    ("--root-radius", "root_radius", float, "MM", "radius of the root vessel, mm (0.5)"),
    ("--gamma", "gamma", float, "G", "bifurcation exponent (3, Murray's law)"),
    ("--length-ratio", "length_ratio", float, "L", "vessel length over radius (10)"),
    ("--pressure", "pressure", float, "MMHG", "inlet pressure, mmHg (100)"),
    ("--capillary-pressure", "capillary_pressure", float, "MMHG", "capillary pressure, mmHg (0)"),
    ("--stiction", "stiction", float, "PA", "coefficient of stiction K, Pa (10)"),
    ("--buoyancy", "buoyancy", float, "A_G", "buoyancy A_g in [0, 1] (1)"),
    ("--solubility", "solubility", float, "S", "gas solubility factor: m = m0 / S (1)"),
    ("--m0", "m0", float, "MIN/MM2", "dissolution constant of air, min/mm^2 (97.5)"),
    ("--n-emboli", "n_emboli", int, "N", "number of emboli (1500)"),
    ("--r-min", "r_min", float, "MM", "smallest radius of the uniform distribution, mm (0)"),
    ("--r-max", "r_max", float, "MM", "largest radius of the uniform distribution, mm (0.3)"),
    ("--rate", "rate", float, "PER_S", "mean arrival rate, emboli per s (1)"),
    ("--start", "t_start", float, "S", "time of the first arrival, s (10)"),
    ("--dt", "dt", float, "S", "time step, s (1)"),
    ("--t-max", "t_max", float, "S", "stop at this time, s (run to washout)"),
]


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario (defaults: the paper's)")
    g.add_argument("--config", metavar="FILE.toml", help="TOML file of parameters, e.g. pressure = 50")
    for flag, field, kind, metavar, help_ in SCENARIO_OPTIONS:
        g.add_argument(flag, dest=field, type=_number(kind, flag), metavar=metavar, help=help_)
    g.add_argument("--rigid", action="store_true", default=None, help="rigid spheres instead of deformable bubbles")
    g.add_argument("--radius", type=_number(float, "--radius"), metavar="MM", help="every embolus of this radius, mm")
    g.add_argument("--lognormal", nargs=2, type=_number(float, "--lognormal"), metavar=("MEDIAN_MM", "SIGMA"),
                   help="log-normal radii: median (mm) and sigma of log(radius)")
    g.add_argument("--thresholds", type=_thresholds, metavar="MIN,MIN,...", help="no-flow durations to report, min (10,60,120)")
    g.add_argument("--tree", metavar="FILE", help="vessel tree file (CSV or .json, docs/trees.md) instead of the symmetric tree")
    g.add_argument("--up", type=_up, metavar="X,Y,Z", help="direction of 'up' for buoyancy on a tree with end points (0,0,1)")


def load_config(path) -> dict:
    try:
        with open(path, "rb") as fh:
            values = tomllib.load(fh)
    except FileNotFoundError:
        raise UsageError(f"--config = {path!r}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"--config = {path!r}: not valid TOML ({exc})") from None
    except OSError as exc:
        raise UsageError(f"--config = {path!r}: cannot be read ({exc.strerror})") from None
    for key in values:
        try:
            check_name(key)
        except ValueError as exc:
            raise UsageError(f"--config = {path!r}: {exc}") from None
    return values


def scenario_from_args(args) -> Scenario:
    values = load_config(args.config) if args.config else {}
    for _, field, *_ in SCENARIO_OPTIONS:
        if getattr(args, field) is not None:
            values[field] = getattr(args, field)
    if args.rigid:
        values["deformable"] = False
    if args.thresholds is not None:
        values["thresholds"] = args.thresholds
    for field in ("tree", "up"):
        if getattr(args, field) is not None:
            values[field] = getattr(args, field)
    if args.radius is not None and args.lognormal is not None:
        raise UsageError("--radius and --lognormal: choose one size distribution")
    if args.radius is not None:
        values.update(distribution="fixed", radius=args.radius)
    if args.lognormal is not None:
        values.update(distribution="lognormal", median=args.lognormal[0], sigma=args.lognormal[1])
    return Scenario.from_dict(values)


def add_run_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("run")
    g.add_argument("--seed", type=_number(int, "--seed"), metavar="N", help="random seed (default: fresh, and printed)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> Parser:
    parser = Parser(prog="embolus", description="Gas bubbles and rigid emboli in the cerebral arterial tree.")
    parser.add_argument("--version", action="version", version=f"embolus {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    run = sub.add_parser("run", help="one run of the model, summarised", description="One run of the model, with the paper's defaults.")
    add_scenario_options(run)
    add_run_options(run)
    run.add_argument("--member", type=_number(int, "--member"), default=0, metavar="K", help="ensemble member to rerun alone (0)")
    out = run.add_argument_group("output")
    out.add_argument("--output", metavar="FILE.csv|FILE.nc", help="write the time series (CSV) or everything (NetCDF)")
    out.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    run.set_defaults(handler=cmd_run)
    from .cli_trees import register

    register(sub)
    return parser


def progress_bar(total: int, quiet: bool, desc: str, unit: str):
    """A tqdm bar on a terminal; None when quiet or when stderr is not a terminal."""
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True)


def describe_sizes(scenario: Scenario) -> str:
    if scenario.distribution == "fixed":
        return f"radius {scenario.radius:g} mm"
    if scenario.distribution == "lognormal":
        return f"radius log-normal, median {scenario.median:g} mm, sigma {scenario.sigma:g}"
    return f"radius uniform on [{scenario.r_min:g}, {scenario.r_max:g}] mm"


def describe(scenario: Scenario) -> str:
    kind = "deformable bubbles" if scenario.deformable else "rigid spheres"
    if scenario.tree is not None:
        from .simulate import tree_for

        t = tree_for(scenario)
        what = f"tree {scenario.tree} ({t.n_vessels} vessels, {t.n_terminals} end arterioles), root radius {t.radius[0] * 1e3:g} mm, "
    else:
        what = f"{scenario.levels}-level tree ({2 ** (scenario.levels - 1)} end arterioles), root radius {scenario.root_radius:g} mm, "
    return what + (
        f"P = {scenario.pressure:g} mmHg, P_cap = {scenario.capillary_pressure:g} mmHg\n"
        f"{scenario.n_emboli} {kind}, {describe_sizes(scenario)}, {scenario.rate:g} /s from {scenario.t_start:g} s; "
        f"A_g = {scenario.buoyancy:g}, m = {scenario.m:g} min/mm^2, K = {scenario.stiction:g} Pa"
    )


def _minutes(seconds) -> str:
    return "n/a" if seconds is None else f"{seconds / 60:.1f} min"


def format_summary(scenario: Scenario, s: dict) -> str:
    over = "; ".join(f"{float(k) / 60:g} min: {100 * v:.3g}%" for k, v in s["over_threshold"].items())
    washout = (
        f"censored at t_max = {scenario.t_max:g} s (emboli still held)" if s["washout_s"] is None
        else f"{_minutes(s['washout_s'])} (last arrival at {_minutes(s['t_last_arrival_s'])}, clear at {_minutes(s['t_clear_s'])})"
    )
    lines = [
        f"embolus {s['version']}: seed {s['seed']}, member {s['member']}",
        describe(scenario),
        "",
        f"emboli:         {s['entered']} entered, {s['exited']} left into the capillaries, {s['dissolved']} dissolved in the tree",
        f"peak blockage:  {100 * s['peak_blocked_fraction']:.2f}% of end arterioles without flow, at {_minutes(s['peak_time_s'])}",
        f"time-integral:  {s['blocked_fraction_integral_s'] / 60:.2f} min of total blockage (sum of f dt)",
        f"no flow for at least  {over} of end arterioles",
        f"washout:        {washout}",
        f"steps:          {s['steps']} of {scenario.dt:g} s{' (censored)' if s['censored'] else ''}",
    ]
    return "\n".join(lines)


def cmd_run(args) -> int:
    from .results import check_output_path
    from .simulate import Prepared, new_seed, simulate, tree_for

    scenario = scenario_from_args(args)
    seed = new_seed() if args.seed is None else args.seed
    if args.output:
        check_output_path(args.output)
    tree = tree_for(scenario)
    bar = progress_bar(Prepared(scenario, tree, seed, args.member).max_steps, args.quiet, "run", "step")
    try:
        result = simulate(scenario, seed=seed, member=args.member, tree=tree,
                          progress=None if bar is None else (lambda k: bar.update(k - bar.n)))
    finally:
        if bar is not None:
            bar.close()
    if args.output:
        result.save(args.output)
    if args.json:
        print(json.dumps(result.summary))
    else:
        print(format_summary(scenario, result.summary))
        if args.output:
            print(f"wrote {args.output}")
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        return args.handler(args)
    except (UsageError, InvalidValue, InvalidType) as exc:
        print(f"embolus: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("embolus: interrupted; no partial file was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

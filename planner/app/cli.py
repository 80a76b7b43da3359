"""The ``aclplan`` command.

User mistakes (bad files, bad options, unreachable angles) end in one line on stderr,
``aclplan: error: ...``, exit status 2, and no output files.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings

import numpy as np

from anatomy import KneeDataError, load_knee

from ..model.kinematics import KinematicsError, KneeMotion
from ..model.mechanism import DrawerLoad
from ..model.statics import StaticsError



class UsageError(ValueError):
    """A bad command-line value."""


def _user_errors():
    from .case import CaseError
    from ..graft.exact import GraftError
    from ..plan.multistart import PlanError
    from ..plan.regions import RegionError

    return (KneeDataError, KinematicsError, StaticsError, UsageError, OSError, CaseError, GraftError, PlanError,
            RegionError)


def parse_flexion(spec: str) -> np.ndarray:
    """'0:120:5' (inclusive stop), '0,15,30' or '30' -> degrees."""
    text = spec.strip()
    try:
        if ":" in text:
            parts = [float(v) for v in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if step <= 0 or stop < start:
                raise UsageError(f"--flexion-deg '{spec}': need start <= stop and a positive step")
            n = int(math.floor((stop - start) / step + 1e-9)) + 1
            if n > 100000:
                raise UsageError(f"--flexion-deg '{spec}': {n} angles is too many (at most 100000)")
            values = start + step * np.arange(n)
        else:
            values = np.array([float(v) for v in text.split(",")])
    except UsageError:
        raise
    except ValueError:
        raise UsageError(f"--flexion-deg '{spec}': expected START:STOP:STEP or a comma list of numbers") from None
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise UsageError(f"--flexion-deg '{spec}': angles must be finite numbers")
    return values


def parse_point_mm(spec: str, option: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in spec.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"{option} '{spec}': expected three numbers X,Y,Z in mm")
    return tuple(v * 1e-3 for v in values)


def _finite(value: str, option: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise UsageError(f"{option} '{value}': not a number") from None
    if not math.isfinite(v):
        raise UsageError(f"{option} '{value}': not a finite number")
    return v


def cmd_simulate(args) -> int:
    from . import report
    from ..model.simulate import simulate

    if args.out:
        report.check_out_dir(args.out)
    knee = load_knee(args.knee)
    motion = KneeMotion(knee)
    load = DrawerLoad(force=_finite(args.load_N, "--load-N"),
                      point_tibia=parse_point_mm(args.load_point_mm, "--load-point-mm"))
    if args.flexion_deg is None:
        degs = parse_flexion("0:120:5")
        upper = math.degrees(motion.reachable_range[1])
        if degs[-1] > upper:
            degs = degs[degs <= upper]
            print(f"aclplan: note: knee '{knee.name}' reaches {upper:.2f} deg; default grid cut there",
                  file=sys.stderr)
    else:
        degs = parse_flexion(args.flexion_deg)
    sim = simulate(knee, np.radians(degs), load, motion)
    files = report.simulation_files(sim) if args.out else None
    if args.json:
        sys.stdout.write(report.json_text(sim.to_dict()))
    else:
        print(report.simulation_table(sim))
    if files:
        written = report.write_outputs(args.out, files)
        print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return 0


def cmd_plan(args) -> int:
    from .plan_cli import run_plan

    return run_plan(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aclplan", description="Kinetostatic knee model and ACL graft planner")
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="forces in every ligament and contact under the anterior drawer")
    sim.add_argument("--knee", default="feikes2003", help="bundled knee name or knee/1 file (default feikes2003)")
    sim.add_argument("--load-N", default="110", help="anterior force on the tibia [N] (default 110)")
    sim.add_argument("--load-point-mm", default="0,0,0",
                     help="where the force acts, tibia frame [mm] (default the tibia-frame origin)")
    sim.add_argument("--flexion-deg", default=None,
                     help="START:STOP:STEP or a comma list (default 0:120:5, cut at the reachable limit)")
    sim.add_argument("--out", default=None, help="folder for CSV, JSON and PNG")
    sim.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    sim.set_defaults(func=cmd_simulate)

    plan = sub.add_parser("plan", help="graft insertion points whose force best matches the intact ACL")
    plan.add_argument("case", nargs="?", default=None, help="case file (default: the bundled demo case)")
    plan.add_argument("--mode", choices=["native", "reconstructed"], default=None)
    plan.add_argument("--out", default=None, help="folder for JSON, CSV and PNG")
    plan.add_argument("--json", action="store_true", help="print one JSON document instead of the report")
    plan.set_defaults(func=cmd_plan)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            status = args.func(args)
        except _user_errors() as exc:
            _flush_warnings(caught)
            message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            print(f"aclplan: error: {message}", file=sys.stderr)
            return 2
    _flush_warnings(caught)
    return status


def _flush_warnings(caught):
    seen = set()
    for w in caught:
        text = str(w.message)
        if text not in seen and issubclass(w.category, UserWarning):
            seen.add(text)
            print(f"aclplan: warning: {text}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The ``aclplan`` command: ``simulate`` and ``plan``.

User mistakes (bad files, fields, options, unreachable angles) end in one line on stderr,
``aclplan: error: ...``, exit status 2, and no output files; Ctrl-C ends with one line and
exit status 130, leaving any output folder as it was.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import warnings

import numpy as np

from anatomy import AclplanError

from .parsing import UsageError, finite, parse_flexion, parse_point_mm

SIMULATE_MAX_ANGLES = 20000
#: the knee ``simulate`` uses without --knee: the generic knee of the published rigid method, and for the compliant
#: model the measured knee (held at rest over 0-90 deg; README, "A measured knee")
DEFAULT_KNEE = {"rigid": "feikes2003", "compliant": "lenhart2015"}


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _v

    try:
        return _v("aclplan")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree without install
        return "unknown"


def progress_wanted(args) -> bool:
    """A progress bar only on a terminal, and never with --json."""
    return not getattr(args, "json", False) and sys.stderr.isatty()


def _emit(args, doc: dict, text: str, files) -> int:
    """Print the document (one JSON document with --json, else the text), then write the files."""
    from . import report

    sys.stdout.write(report.json_text(doc) if args.json else text + "\n")
    if files:
        report.announce(report.write_outputs(args.out, files))
    return 0


def _compliant(args, knee, motion, degs) -> int:
    from ..model.compliant import CompliantKnee
    from ..model.drawer import drawer, to_dict
    from . import compliant_report

    loads = parse_flexion(args.load_N, "--load-N", 200) if ":" in args.load_N or "," in args.load_N else \
        np.array([finite(args.load_N, "--load-N")])
    if np.any(loads < 0):
        raise UsageError(f"--load-N '{args.load_N}': a drawer load must not be negative")
    point = None if args.load_point_mm is None else knee.from_file_frame(np.array(parse_point_mm(args.load_point_mm, "--load-point-mm")))
    sim = drawer(CompliantKnee(knee, tuple(args.remove or ())), np.radians(degs), loads, point, motion)
    doc = to_dict(sim)
    return _emit(args, doc, compliant_report.table(sim), compliant_report.files(sim, doc) if args.out is not None else None)


def cmd_simulate(args) -> int:
    from anatomy import load_knee

    from ..model.kinematics import KneeMotion
    from ..model.mechanism import DrawerLoad
    from ..model.simulate import simulate
    from . import report, simulate_report

    if args.out is not None:
        report.check_out_dir(args.out)
    if args.remove and args.model != "compliant":
        raise UsageError("--remove needs --model compliant (the rigid model has exactly five constraints)")
    knee = load_knee(args.knee or DEFAULT_KNEE[args.model])
    degs = None if args.flexion_deg is None else parse_flexion(args.flexion_deg, "--flexion-deg", SIMULATE_MAX_ANGLES)
    motion = KneeMotion(knee)
    if degs is None:
        degs = parse_flexion("0:120:5")
        upper = math.degrees(motion.reachable_range[1])
        if degs[-1] > upper:
            degs = degs[degs <= upper]
            print(f"aclplan: note: knee '{knee.name}' reaches {upper:.2f} deg; default grid cut there", file=sys.stderr)
    if args.model == "compliant":
        return _compliant(args, knee, motion, degs)
    load = DrawerLoad(force=finite(args.load_N, "--load-N"),
                      point_tibia=tuple(knee.from_file_frame(np.array(parse_point_mm(args.load_point_mm or "0,0,0", "--load-point-mm")))))
    sim = simulate(knee, np.radians(degs), load, motion)
    doc = sim.to_dict()
    if load.force <= 0:
        doc["flags_load"] = f"--load-N {load.force:g}: not an anterior drawer (the force must be positive)"
    if load.force <= 0 and not args.json:
        print(f"aclplan: warning: {doc['flags_load']}", file=sys.stderr)
    return _emit(args, doc, simulate_report.simulation_table(sim),
                 simulate_report.simulation_files(sim, doc) if args.out is not None else None)


def plan_case_path(case, mode):
    """The case ``aclplan plan`` plans: the one named, else the bundled demo, in compliant mode the compliant demo (on
    the measured lenhart2015: that mode's default knee)."""
    from .case import compliant_demo_path

    return compliant_demo_path() if case is None and mode == "compliant" else case


def cmd_plan(args) -> int:
    from ..planning.multistart import solve_plan
    from . import plan_doc, plan_text, report
    from .case import load_case

    if args.out is not None:
        report.check_out_dir(args.out)
    case = load_case(plan_case_path(args.case, args.mode), args.mode)
    result = solve_plan(case.problem, progress=progress_wanted(args))
    doc = plan_doc.to_dict(result)
    doc["provenance"] = plan_doc.provenance(case)
    files = None
    if args.out is not None:  # render everything before writing anything
        from .plan_figures import plan_files

        files = plan_files(result, doc)
    return _emit(args, doc, plan_text.text(doc), files)


def cmd_calibrate(args) -> int:
    from .calibrate_cli import cmd_calibrate as run

    return run(args)


class Parser(argparse.ArgumentParser):
    """argparse with the tool's own error line: a bad option is one line ``aclplan: error: ...`` naming the
    command and the option (no usage dump), raised as a UsageError so that every error path is one."""

    #: a missing sub-command, in user words
    MISSING = {"COMMAND": "name a command: simulate, plan, calibrate or knee (aclplan --help lists them)",
               "KNEE_COMMAND": "say what to do with knees: build (aclplan knee build MARKUPS --out KNEE.toml) or import "
                                   "(aclplan knee import MODEL.osim --contacts FILE --out KNEE.toml)"}

    def error(self, message):
        for metavar, words in self.MISSING.items():
            if message.endswith(f"required: {metavar}"):
                message = words
        where = self.prog.replace("aclplan", "", 1).strip()
        raise UsageError(f"{where}: {message}" if where else message)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="aclplan", description="Kinetostatic knee model and ACL graft planner")
    parser.add_argument("--version", action="version", version=f"aclplan {version()}", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                help="simulate, plan, calibrate or knee (aclplan COMMAND --help for each)")
    sim = sub.add_parser("simulate", help="forces in every ligament and contact under the anterior drawer")
    sim.add_argument("--knee", default=None, help="bundled knee name or knee/1 file (default feikes2003; with --model "
                     "compliant the measured lenhart2015)")
    sim.add_argument("--model", choices=["rigid", "compliant"], default="rigid",
                     help="rigid: the published 1-DOF mechanism (default); compliant: elastic fibres, unilateral contacts")
    sim.add_argument("--load-N", default="110", help="anterior force on the tibia [N] (default 110); with --model "
                                                    "compliant also START:STOP:STEP or a list (a load-ATT curve)")
    sim.add_argument("--load-point-mm", default=None,
                     help="where the force acts, tibia frame of the knee file [mm] (default the tibia-frame origin, "
                          "or the knee file's [compliance] load_point_mm)")
    sim.add_argument("--remove", action="append", metavar="LIGAMENT",
                     help="compliant model: leave out a ligament or fibre (repeatable), e.g. --remove ACL")
    sim.add_argument("--flexion-deg", default=None,
                     help=f"START:STOP:STEP or an increasing comma list, at most {SIMULATE_MAX_ANGLES} angles "
                          "(default 0:120:5, cut at the reachable limit)")
    sim.add_argument("--out", default=None, help="folder for CSV, JSON and PNG (replaced whole)")
    sim.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    sim.set_defaults(func=cmd_simulate)
    plan = sub.add_parser("plan", help="graft insertion points whose force best matches the intact ACL")
    plan.add_argument("case", nargs="?", default=None, help="case file (default: the bundled demo case; with --mode "
                      "compliant the compliant demo on the measured lenhart2015)")
    plan.add_argument("--mode", choices=["native", "reconstructed", "compliant"], default=None,
                      help="graft model: native (intact motion, the original method), reconstructed "
                           "(the graft is the fifth constraint) or compliant (the graft a spring fixed with a "
                           "pretension in the compliant knee); default: the case file's")
    plan.add_argument("--out", default=None, help="folder for JSON, CSV, PNG and report.html (replaced whole)")
    plan.add_argument("--json", action="store_true", help="print one JSON document instead of the report")
    plan.set_defaults(func=cmd_plan)
    cal = sub.add_parser("calibrate", help="fit the compliant knee's reference strains to measured laxity")
    cal.add_argument("knee", help="bundled knee name or knee/1 file with [[fibre]] tables")
    cal.add_argument("--laxity", action="append", metavar="FLEXION_DEG:LOAD_N:ATT_MM",
                     help="a measured anterior tibial translation (repeat for several points)")
    cal.add_argument("--fit-stiffness", action="store_true", help="also fit one scale factor of every fibre's stiffness")
    cal.add_argument("--out", required=True, help="the calibrated knee/1 file to write")
    cal.add_argument("--json", action="store_true", help="print one JSON document instead of the tables")
    cal.set_defaults(func=cmd_calibrate)
    from .knee_cli import add_parser

    add_parser(sub)
    return parser


def _flush_warnings(caught, prog):
    seen = set()
    for w in caught:
        text = str(w.message)
        if text not in seen and issubclass(w.category, UserWarning):
            seen.add(text)
            print(f"{prog}: warning: {text}", file=sys.stderr)


class _QuietInterrupts:
    """sys.stderr, without the warning CasADi prints when IPOPT sees a Ctrl-C ("KeyboardInterruptException"):
    the run ends with its own single line.  Text that does not start a CasADi message passes at once
    (a progress bar's carriage returns are not held back)."""

    PREFIX = "CasADi - "

    def __init__(self, base):
        self.base, self.held = base, ""

    def write(self, text):
        if not self.held and not (self.PREFIX.startswith(text[:len(self.PREFIX)]) or text.startswith(self.PREFIX)):
            return self.base.write(text)
        self.held += text
        if not (self.PREFIX.startswith(self.held) or self.held.startswith(self.PREFIX)):
            out, self.held = self.held, ""
            return self.base.write(out)
        while "\n" in self.held:
            line, self.held = self.held.split("\n", 1)
            if "KeyboardInterruptException" not in line:
                self.base.write(line + "\n")
        return len(text)

    def flush(self):
        self.base.flush()

    def __getattr__(self, name):
        return getattr(self.base, name)


def _on_sigint(signum, frame):
    from .report import INTERRUPTED

    INTERRUPTED.set()
    raise KeyboardInterrupt


def guarded(fn, *args, prog: str = "aclplan") -> int:
    """Run ``fn(*args)``: a user error is one line and exit 2, Ctrl-C one line and exit 130.

    A Ctrl-C is remembered even where a solver catches it (IPOPT stops and returns), so the run
    still ends with 130 and writes nothing."""
    import signal

    from .report import INTERRUPTED

    INTERRUPTED.clear()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_sigint)
    stderr = sys.stderr
    sys.stderr = quiet = _QuietInterrupts(stderr)
    try:
        return _guarded(fn, args, prog)
    finally:
        if quiet.held and "KeyboardInterruptException" not in quiet.held:
            stderr.write(quiet.held)
        sys.stderr = stderr


def _guarded(fn, args, prog) -> int:
    from .report import INTERRUPTED

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            status = fn(*args)
            if INTERRUPTED.is_set():
                raise KeyboardInterrupt
        except AclplanError as exc:
            _flush_warnings(caught, prog)
            message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            print(f"aclplan: error: {message}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"{prog}: interrupted (no output written)", file=sys.stderr)
            return 130
        except Exception:  # a Ctrl-C raised inside a C extension's call surfaces as its SystemError
            if not INTERRUPTED.is_set():
                raise
            print(f"{prog}: interrupted (no output written)", file=sys.stderr)
            return 130
    _flush_warnings(caught, prog)
    return status


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(f"aclplan: error: {exc}", file=sys.stderr)
        return 2
    return guarded(args.func, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

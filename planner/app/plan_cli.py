"""``aclplan plan``: plan a case file (default: the bundled demo case)."""

from __future__ import annotations

import sys

from . import plan_report, report
from .case import load_case, with_mode
from ..plan.multistart import solve_plan


def run_plan(args) -> int:
    if args.out:
        report.check_out_dir(args.out)
    case = load_case(args.case)
    if args.mode and args.mode != case.problem.mode:
        case = with_mode(case, args.mode)
    result = solve_plan(case.problem)
    doc = plan_report.to_dict(case, result)
    files = None
    if args.out:  # render everything before writing anything
        pngs = {"forces.png": plan_report.force_plot(result, doc), "regions.png": plan_report.region_plot(result, doc)}
        files = {"plan.json": report.json_text(doc), **plan_report.csv_files(doc), **pngs,
                 "report.html": plan_report.html_page(case, result, doc, pngs)}
    if args.json:
        sys.stdout.write(report.json_text(doc))
    else:
        print(plan_report.text(case, result, doc))
    if files:
        written = report.write_outputs(args.out, files)
        print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return 0

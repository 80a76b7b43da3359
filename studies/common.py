"""What every study shares: its configuration (validated: unknown keys are an error), the
output folder check, and the guarded entry point (one-line errors, exit 2; Ctrl-C exit 130)."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

from anatomy import AclplanError
from anatomy.fields import read_toml


class StudyError(AclplanError):
    """A bad study configuration or option."""


def load_config(default: Path, override: dict | None = None, path: str | None = None) -> dict:
    """The study's default config, updated by a config file and then by explicit values;
    a key the default does not have is an error naming it."""
    cfg = tomllib.loads(default.read_text())
    for source, extra in ((path, read_toml(Path(path), "config file", StudyError) if path else {}),
                          ("options", override or {})):
        unknown = sorted(set(extra) - set(cfg))
        if unknown:
            raise StudyError(f"{source}: unknown config key '{unknown[0]}' (allowed: {', '.join(sorted(cfg))})")
        cfg.update(extra)
    return cfg


def check_modes(modes) -> None:
    """The config's 'modes': each one of the planner's graft models."""
    bad = [m for m in modes if m not in ("native", "reconstructed", "compliant")]
    if bad:
        raise StudyError(f"config 'modes': unknown mode '{bad[0]}' (native, reconstructed, compliant)")


def positive_int(cfg: dict, key: str, maximum: int | None = None) -> int:
    v = cfg[key]
    if not isinstance(v, int) or isinstance(v, bool) or v < 1 or (maximum is not None and v > maximum):
        raise StudyError(f"config '{key}' must be a positive integer" + (f" (at most {maximum})" if maximum else "")
                         + f" (got {v!r})")
    return v


def parser(study: str, doc: str, out_help: str, case: bool = False):
    """The options every study takes: [CASE], --config, --out, --json (add the study's own after)."""
    from planner.app.cli import Parser

    p = Parser(prog=f"python -m studies.{study}", description=" ".join(doc.strip().split("\n\n")[0].split()))
    if case:
        p.add_argument("case", nargs="?", default=None, help="case file (default: the bundled demo case)")
    p.add_argument("--config", default=None, help=f"a TOML file overriding keys of studies/{study}/config.toml")
    p.add_argument("--out", default=None, help=f"folder for {out_help} (replaced whole)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON document")
    return p


def report_body(args, run, document, text) -> int:
    """The usual study body: run with warnings silenced (``--out`` and ``--config`` passed on), print
    the JSON document or the text table, then say which files were written."""
    import json
    import warnings

    from planner.app.report import announce

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run({"out": args.out} if args.out is not None else {}, args.config)
    print(json.dumps(document(res), indent=2) if args.json else text(res))
    announce(res.get("written"))
    return 0


def main(parser, body, argv=None) -> int:
    """Parse the arguments and run ``body(args)`` guarded like the aclplan command."""
    from planner.app.cli import UsageError, guarded

    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    except UsageError as exc:
        print(f"aclplan: error: {exc}", file=sys.stderr)
        return 2
    status = guarded(body, args, prog=parser.prog)
    if argv is None:  # run from the command line
        from planner.app.entry import finish

        return finish(status)
    return status

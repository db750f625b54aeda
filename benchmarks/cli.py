"""``escher bench``: run the benchmark suite, write results.json and docs/BENCHMARKS.md."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from escher.argtypes import output_file
from escher.errors import EscherError

from . import report, suite

REPO = Path(__file__).resolve().parent.parent


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="short runs (under ~90 s; what the test suite runs): indicative numbers only")
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results.json", metavar="FILE",
                   help="results file (default benchmarks/results.json)")
    p.add_argument("--doc", type=Path, metavar="FILE",
                   help="Markdown report to write (default docs/BENCHMARKS.md when --out is the default, "
                        "else next to --out)")
    p.add_argument("--only", nargs="+", metavar="NAME", choices=suite.NAMES,
                   help=f"run only these benchmarks: {', '.join(suite.NAMES)}")
    p.add_argument("--merge", action="store_true",
                   help="keep the other benchmarks' results already in --out and replace only those run now "
                        "(with --only: re-measure one benchmark without re-running the suite)")
    p.add_argument("--report-only", action="store_true",
                   help="do not measure: regenerate the Markdown report from --out")


def _stop_on_sigterm() -> None:
    """SIGTERM unwinds like Ctrl-C, so every stack a benchmark started is shut down."""

    def on_term(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, on_term)


def cmd_bench(args: argparse.Namespace) -> int:
    default_out = args.out.resolve() == (REPO / "benchmarks" / "results.json").resolve()
    doc_path = args.doc or ((REPO / "docs" / "BENCHMARKS.md") if default_out else args.out.with_suffix(".md"))
    # Before the measurements (minutes of them): a path they could not be written to.
    output_file(doc_path, "report")
    if not args.report_only:
        output_file(args.out, "results file")
    if args.report_only:
        if not args.out.is_file():
            print(f"escher bench: {args.out} does not exist; run the benchmarks first", file=sys.stderr)
            return 2
        report.main(args.out, doc_path)
        print(f"wrote {doc_path}")
        return 0

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    _stop_on_sigterm()

    doc: dict[str, Any] = suite.run(quick=args.quick, only=args.only, log=log)
    seconds = doc["total_seconds"]
    if args.merge and args.out.is_file():
        doc = suite.merge(json.loads(args.out.read_text()), doc)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    report.write(doc, doc_path)
    for fig in doc["figures"].values():
        value = fig["value"] if fig["value"] is not None else f"not measured ({fig['not_measured']})"
        met = {True: "met", False: "MISSED", None: ""}[fig["met"]]
        print(f"{fig['figure']}: {value} {fig['unit'] if fig['value'] is not None else ''} (goal {fig['goal']}) {met}")
    rh = doc["results"].get("realtime_heads")
    if rh and "realtime_heads" in doc["seconds"]:  # measured in this run
        print(f"heads held in realtime: {rh['held']}{' (the cap; more may hold)' if rh['capped'] else ''}")
    print(f"wrote {args.out} and {doc_path} in {seconds} s")
    return 1 if doc["errors"] else 0


def register(subparsers: Any) -> None:
    """Add ``escher bench`` to the ``escher`` command's sub-commands."""
    p = subparsers.add_parser("bench", help="run the benchmark suite (loop speed, latency, stage costs, scaling)")
    add_arguments(p)
    p.set_defaults(func=cmd_bench)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="escher bench", description=(__doc__ or "").strip())
    add_arguments(parser)
    try:
        return cmd_bench(parser.parse_args(argv))
    except EscherError as exc:
        print(f"escher bench: {exc}", file=sys.stderr)
        return 2

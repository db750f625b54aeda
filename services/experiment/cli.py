"""``escher reproduce`` and ``escher analyze``: the paper's gaze experiments, end to end.

``reproduce`` runs every run of :func:`.plan.plan` for each seed through the real
stack (one launcher-started set of processes per run), then scores the recordings and
writes ``report.md``, ``metrics.json`` and the figures. ``analyze`` recomputes the same
from a report folder's recordings alone, or summarises one recording.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from escher.argtypes import output_folder
from escher.errors import EscherError

# The experiment's modules (the simulator among them) are imported by the commands that
# use them, not here: every `escher` command builds this parser.
if TYPE_CHECKING:
    from .jobs import Job
    from .plan import Run


def _progress(i: int, n: int, text: str, started: float) -> None:
    width = 24
    done = int(width * i / n)
    elapsed = time.monotonic() - started
    eta = "" if i == 0 else f", about {elapsed / i * (n - i):.0f} s left"
    line = f"[{'#' * done}{'.' * (width - done)}] {i}/{n} {text:<32} {elapsed:5.0f} s{eta}"
    # On a terminal the bar redraws in place; in a log, one line per step.
    sys.stderr.write(f"\r{line}   " if sys.stderr.isatty() else line + "\n")
    sys.stderr.flush()


MEMORY_RUNS = "memory"  # `--only memory`: the memory's runs of every seed


def _run_dir(out: Path, seed: int, run: Run) -> Path:
    return out / f"seed{seed}" / run.name


def plan_document(seeds: list[int], quick: bool, memory: bool, variant: Variant | None = None) -> dict:
    """What ``plan.json`` holds: every run of every seed, gaze and memory, as the code plans them.
    A test compares the committed report's plan.json with this, so the committed report can
    never silently describe other code. ``variant``: another head, datasheet or learners
    (recorded only when given, so ESCHeR's own plan dumps as it did)."""
    from .memory_plan import memory_plan
    from .plan import plan

    v = variant or Variant()
    doc: dict = {"quick": quick, "seeds": seeds, "memory": memory,
                 "runs": {str(s): [r.model_dump(mode="json") for r in plan(s, quick, **v.plan_args())]
                          for s in seeds}}
    if variant is not None:
        doc["variant"] = v.described()
    if memory:
        doc["memory_runs"] = {str(s): [m.model_dump(mode="json") for m in memory_plan(s, quick)] for s in seeds}
    return doc


class Variant:
    """A reproduction on another head, with another datasheet lens, or of some learners only:
    ``--head``, ``--datasheet``, ``--learners``; with extra runs (``--extra``) or the radial
    learner's one credit per reading (``--credit-once``). The files are read once and go into
    the plan inline, so a report folder stays complete wherever its files were."""

    def __init__(self, head: str | None = None, datasheet: str | None = None,
                 learners: tuple[str, ...] | None = None, extras: tuple[str, ...] = (),
                 credit_once: bool = False) -> None:
        from escher.services.optics.description import load_head

        from .plan import LEARNERS

        self.head_file, self.datasheet_file = head, datasheet
        self.head = load_head(head) if head else None
        self.datasheet = load_head(datasheet) if datasheet else None
        self.learners = learners or LEARNERS
        self.extras = extras
        self.credit_once = credit_once

    def plan_args(self) -> dict:
        return {"head": self.head, "datasheet": self.datasheet, "learners": self.learners, "extras": self.extras,
                "credit_once": self.credit_once}

    def described(self) -> dict:
        """For plan.json and the report: what differs from ESCHeR's own reproduction."""
        return {"head": f"{self.head.name} ({self.head_file})" if self.head else None,
                "datasheet": f"{self.datasheet.name} ({self.datasheet_file})" if self.datasheet else None,
                "learners": list(self.learners), "extras": list(self.extras),
                **({"credit_once": True} if self.credit_once else {})}


def _learners(text: str) -> tuple[str, ...]:
    from .plan import LEARNERS

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in LEARNERS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"expected learners from {', '.join(LEARNERS)}, comma-separated; "
                                         f"got {text!r}")
    return tuple(dict.fromkeys(names))


def _jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of runs at once, at least 1, got {text!r}")
    return value


def _extra(text: str) -> str:
    from .plan import EXTRAS

    if text not in EXTRAS:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(EXTRAS)}; got {text!r}")
    return text


def _commit() -> str | None:
    """The checkout's commit (with ``+`` if the work tree has changes), if it is a git checkout."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+" if dirty else "") if head else None


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def cmd_reproduce(args: argparse.Namespace) -> int:
    if args.seeds < 1:
        raise EscherError(f"--seeds must be at least 1, got {args.seeds}")
    variant = None
    head, datasheet, learners = (getattr(args, k, None) for k in ("head", "datasheet", "learners"))
    extras = tuple(dict.fromkeys(getattr(args, "extra", None) or ()))
    if (head or datasheet or learners) and not args.no_memory:
        raise EscherError("--head, --datasheet and --learners apply to the gaze runs only: add --no-memory "
                          "(the memory's runs are planned on ESCHeR's head)")
    credit_once = bool(getattr(args, "credit_once", False))
    if head or datasheet or learners or extras or credit_once:
        variant = Variant(head, datasheet, learners, extras, credit_once)  # a bad head file: one line
    out = output_folder(Path(args.out or Path("reports") / datetime.now().strftime("reproduce_%Y%m%d_%H%M%S")),
                        "report folder")
    from .plan import plan

    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    plans = {seed: plan(seed, args.quick, **(variant or Variant()).plan_args()) for seed in seeds}
    if args.only:
        unknown = sorted(set(args.only) - {r.name for r in plans[seeds[0]]} - {MEMORY_RUNS})
        if unknown:
            raise EscherError(f"unknown runs {unknown}; runs are {[r.name for r in plans[seeds[0]]]}"
                              f" and {MEMORY_RUNS!r} (the memory's runs)")
    memory = not args.no_memory and (not args.only or MEMORY_RUNS in args.only)
    doc = plan_document(seeds, args.quick, memory=memory, variant=variant)
    commit = _commit()
    (out / "plan.json").write_text(json.dumps(doc, indent=1))
    (out / "commit.txt").write_text(f"{commit or 'unknown'}\n")
    jobs = reproduce_jobs(out, seeds, plans, args.quick, memory, args.only)
    started = time.monotonic()
    if not run_jobs("reproduce", jobs, args, out, "no report written", started):
        return 130
    _progress(len(jobs), len(jobs), "scoring", started)
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    if args.only:
        print(f"ran {len(jobs)} runs into {out}; `escher analyze {out}` scores a complete report")
        return 0
    summary = analyze_report(out, wall_s=time.monotonic() - started)
    print(f"report: {out / 'report.md'}")
    _print_headline(summary)
    return 0


def run_jobs(command: str, jobs: list[Job], args: argparse.Namespace, out: Path, nothing: str,
             started: float) -> bool:
    """Run ``jobs`` ``args.jobs`` at a time (:class:`.jobs.Schedule`), a progress line as each
    starts; True once all are done. Interrupted (Ctrl-C, SIGTERM, or a run's launcher
    stopped by a signal): every run's stack is stopped by then (the harness waits for its
    launcher), one line says so and which runs were going, and False. Nothing is scored
    then: results from runs cut short would look like results."""
    from .jobs import Schedule, default_jobs
    from .stack import RunInterrupted

    schedule = Schedule(jobs, slots=args.jobs or default_jobs(), port=args.port,
                        on_start=lambda done, label: _progress(done, len(jobs), label, started))
    previous = signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops as Ctrl-C does
    try:
        schedule.run()
        return True
    except (KeyboardInterrupt, RunInterrupted) as exc:
        why = str(exc) if isinstance(exc, RunInterrupted) else \
            f"interrupted{f' by {exc}' if str(exc) else ''}"
        sys.stderr.write(("\n" if sys.stderr.isatty() else "") +
                         f"escher {command}: {why} (during {', '.join(schedule.running) or 'the first run'}); "
                         f"its processes are stopped; {nothing} ({schedule.done} of {len(jobs)} complete in "
                         f"{out})\n")
        return False
    finally:
        signal.signal(signal.SIGTERM, previous)


def reproduce_jobs(out: Path, seeds: list[int], plans: dict[int, list[Run]], quick: bool, memory: bool,
                   only: list[str] | None) -> list[Job]:
    """Every run of the reproduction as a :class:`.jobs.Job`: each seed's gaze runs (``only``:
    those named), then, with ``memory``, each seed's memory runs; each waits for the run
    it resumes from, if that run is one of them (``--only``: an earlier reproduction's)."""
    from .jobs import Job
    from .memory_plan import memory_plan
    from .memory_stack import memory_jobs
    from .stack import execute

    jobs: list[Job] = []
    for seed in seeds:
        ck = out / f"seed{seed}" / "checkpoints"
        for run in plans[seed]:
            if only and run.name not in only:
                continue

            def gaze(port: int, run: Run = run, seed: int = seed, ck: Path = ck) -> object:
                resume = ck / run.resume_from if run.resume_from else None
                return execute(run, _run_dir(out, seed, run), port, f"s{seed}-{run.name.replace('_', '-')}",
                               ck / run.name, resume=resume)

            jobs.append(Job(f"{seed}/{run.name}", f"seed {seed} {run.name}", run.duration_s, gaze,
                            _after(seed, run.resume_from, only)))
    for seed in seeds if memory else ():
        jobs += memory_jobs(out, seed, memory_plan(seed, quick))
    return jobs


def _after(seed: int, resume_from: str | None, only: list[str] | None) -> str | None:
    """The job a gaze run waits for: the run it resumes from, unless ``--only`` leaves that
    run out (it resumes an earlier reproduction's checkpoints then)."""
    if resume_from is None or (only and resume_from not in only):
        return None
    return f"{seed}/{resume_from}"


def analyze_report(out: Path, wall_s: float | None = None) -> dict:
    """Score every run of a report folder and write metrics.json, report.md, figures."""
    from . import report, score
    from .memory_report import memory_report
    from .plan import LEARNERS, Run, run_name

    meta_plan = json.loads((out / "plan.json").read_text())
    per_seed = []
    first_data = None
    first_runs: list[Run] = []
    sim_s = 0.0
    for seed in meta_plan["seeds"]:
        runs = [Run.model_validate(r) for r in meta_plan["runs"][str(seed)]]
        data = {}
        for run in runs:
            recording = _run_dir(out, seed, run) / "run.mcap"
            if not recording.is_file():
                raise EscherError(f"{recording} is missing: run `escher reproduce` to completion first")
            data[run.name] = score.load(recording)
            sim_s += run.duration_s
        per_seed.append(report.score_seed(runs, data))
        if first_data is None:
            first_data, first_runs = data, runs
    summary = report.aggregate(per_seed)
    names = []
    if first_data:
        have = {r.name for r in first_runs}
        for learner in LEARNERS:
            if run_name("fixation", learner) in have:
                names += report.figures(first_runs, first_data, out, learner)
    names.append(report.table_figure(summary, out))
    memory_md, memory = "", dict[str, object]()
    if meta_plan.get("memory"):
        memory_md, memory_figures, memory = memory_report(out, meta_plan["seeds"], meta_plan["quick"])
        names += memory_figures
    previous = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").is_file() else {}
    wall = wall_s if wall_s is not None else previous.get("meta", {}).get("wall_s") or math.nan
    meta = {"seeds": len(per_seed), "quick": meta_plan["quick"],
            "runs": sum(len(r) for r in meta_plan["runs"].values()),
            "memory": bool(meta_plan.get("memory")),
            "commit": (out / "commit.txt").read_text().strip() if (out / "commit.txt").is_file() else None,
            "wall_s": wall, "sim_s": sim_s, "figures": names,
            **{k: v for k, v in (meta_plan.get("variant") or {}).items()
               if k in ("head", "datasheet", "credit_once") and v}}
    (out / "metrics.json").write_text(json.dumps(
        report.jsonable({"meta": meta, "summary": summary, "per_seed": per_seed, "memory": memory}),
        indent=1, allow_nan=False))
    (out / "report.md").write_text(report.markdown(summary, meta, memory_md))
    return summary


def _print_headline(summary: dict) -> None:
    from . import report

    present = report.learners_in(summary)
    for row in report.ROWS:
        if row.goal is None:
            continue
        shown = []
        for name in present:
            stat = summary.get(report.section_of(name, row.section), {}).get(row.name)
            if stat is not None:
                tag = "" if name == "paper" else f"{name} "
                shown.append(f"{tag}{report._fmt(row.value(stat))} ({row.met(stat).strip('*')})")
        if shown:
            print(f"  {row.label}: {'; '.join(shown)} (paper {row.paper}; goal "
                  f"{'≤' if row.cmp == 'le' else '≥'} {report._fmt(row.goal)})")


def cmd_stability(args: argparse.Namespace) -> int:
    """Run the stability experiment's phases for each seed, with and without the memory,
    and write ``stability.json`` (per seed and arm: error in (c) / end of (a), the curve)."""
    from . import report
    from .stability import PHASES_FILE, figure, markdown, score_stability, stability_jobs

    if args.seeds is None:
        args.seeds = 2 if args.quick else 5
    if args.seeds < 1:
        raise EscherError(f"--seeds must be at least 1, got {args.seeds}")
    out = Path(args.out or Path("reports") / datetime.now().strftime("stability_%Y%m%d_%H%M%S"))
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    jobs = [job for seed in seeds for job in stability_jobs(out, seed, args.quick)]
    if not run_jobs("stability", jobs, args, out, "nothing scored", time.monotonic()):
        return 130
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    results = {}
    for seed in seeds:
        results[str(seed)] = score_stability(out, seed)
        for arm, r in results[str(seed)].items():
            print(f"seed {seed}, {arm}: error in (c) / end of (a) {report._fmt(r['c_over_end_of_a'])}")
    (out / "stability.json").write_text(json.dumps(report.jsonable(
        {"phases": PHASES_FILE.read_text(), "quick": args.quick, "commit": _commit(), "seeds": results}),
        indent=1, allow_nan=False))
    (out / "stability.md").write_text(markdown(results, args.quick)
                                      + f"\n![{figure(results, out / 'stability_curve.png')}]"
                                      "(stability_curve.png)\n")
    print(f"results: {out / 'stability.md'}, {out / 'stability.json'}")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    """Rescore each target: a report folder (its report rewritten) or one recording (its
    scores as JSON; several recordings: one JSON object keyed by file). Every target is
    checked before any work, so a mistyped one costs nothing."""
    targets = [Path(t) for t in args.targets]
    for target in targets:
        if target.is_dir() and not (target / "plan.json").is_file():
            raise EscherError(f"{target} is not a report folder (no plan.json)")
        if not target.exists():
            raise EscherError(f"{target} does not exist")
    scores = {}
    for target in targets:
        if target.is_dir():
            analyze_report(target)
            print(f"report: {target / 'report.md'}")
        else:
            scores[str(target)] = _recording_scores(target, args.start)
    if len(scores) == 1 and len(targets) == 1:
        print(json.dumps(next(iter(scores.values())), indent=1, allow_nan=False))
    elif scores:
        print(json.dumps(scores, indent=1, allow_nan=False))
    return 0


def _recording_scores(target: Path, start: float) -> object:
    from . import report, score

    try:
        data = score.load(target)
    except ValueError as exc:
        raise EscherError(str(exc)) from exc
    result = {
        "frames": data.frames, "duration_s": float(data.t[-1]) if data.frames else 0.0,
        "rms_px": {e: score.rms_px(data, (e,), start) for e in ("left", "right")},
        "residual_deg": {e: dict(zip(("max", "rms"), score.residual_deg(data, e, start), strict=True))
                         for e in ("left", "right")},
        "dominance_time_s": {j: score.dominance_time(data, j) for j in data.dominance},
        "problems": data.problems,
    }
    return report.jsonable(result)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="run the paper's gaze experiments and write a report")
    p.add_argument("--quick", action="store_true", help="shorter runs, one seed by default (a few minutes)")
    p.add_argument("--seeds", type=int, help="seeds to run (default 5, or 1 with --quick)")
    p.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--out", help="report folder (default reports/reproduce_<date>_<time>)")
    p.add_argument("--only", nargs="+", metavar="RUN",
                   help="run only these runs (no report); 'memory': the memory's runs (an existing "
                        "report folder's other recordings stay, `escher analyze` then scores them all)")
    p.add_argument("--no-memory", action="store_true", help="skip the memory experiments (§4)")
    p.add_argument("--head", metavar="FILE", help="run every gaze run on this head description (deploy/heads/; "
                                                  "needs --no-memory)")
    p.add_argument("--datasheet", metavar="FILE", help="give vision this head description's lens, not the real "
                                                       "one (a datasheet that is off; needs --no-memory)")
    p.add_argument("--learners", type=_learners, metavar="NAMES",
                   help="only these learners' runs, comma-separated (paper, radial; the shared runs stay; "
                        "needs --no-memory)")
    p.add_argument("--extra", type=_extra, action="append", metavar="RUN",
                   help="add a run the default plan does not have yet (hold_release: tilt and both eyes "
                        "held 1 s then released, every 4 s, after fixation); repeatable")
    p.add_argument("--credit-once", action="store_true",
                   help="the radial learner credits one output per encoder reading (FelParams."
                        "radial_credit_once; docs/robustness): not yet the default")
    p.add_argument("--jobs", type=_jobs, metavar="N",
                   help="runs at once (default: half the usable cores, at least 2; lockstep runs give the "
                        "same results however many share the machine)")
    p.add_argument("--port", type=int, help="router port of the first run at once (the next ones: port + 1, "
                                            "...; default: a free one for each run)")
    p.set_defaults(func=_reproduce_defaults)

    p = sub.add_parser("stability", help="the memory's long-term stability experiment (phases a, b, c; "
                                         "with and without the memory)")
    p.add_argument("--quick", action="store_true", help="shorter phases")
    p.add_argument("--seeds", type=int, help="seeds to run (default 5, or 2 with --quick)")
    p.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--out", help="output folder (default reports/stability_<date>_<time>)")
    p.add_argument("--jobs", type=_jobs, metavar="N",
                   help="runs at once (default: half the usable cores, at least 2; the two arms of a seed "
                        "and the seeds go side by side, each phase after the one it resumes)")
    p.add_argument("--port", type=int, help="router port of the first run at once (the next ones: port + 1, "
                                            "...; default: a free one for each run)")
    p.set_defaults(func=cmd_stability)

    p = sub.add_parser("analyze", help="recompute a report's figures from its recordings")
    p.add_argument("targets", nargs="+", metavar="TARGET",
                   help="report folders, or runs' recordings (run.mcap); several as a shell "
                   "glob gives them (reports/reproduce_*/)")
    p.add_argument("--start", type=float, default=0.0, help="for recordings: score from this time (s)")
    p.set_defaults(func=cmd_analyze)


def _reproduce_defaults(args: argparse.Namespace) -> int:
    if args.seeds is None:
        args.seeds = 1 if args.quick else 5
    return cmd_reproduce(args)

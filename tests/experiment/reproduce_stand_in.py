"""``escher reproduce`` with every run's stack replaced by stand-ins (for the interrupt tests).

``python reproduce_stand_in.py OUT RUNS [JOBS]``: ``escher reproduce --quick --no-memory --out OUT
--jobs JOBS`` (default 1) over the first RUNS runs of the quick plan, each run's stack two processes of the real
launcher: ``slow`` (starts first, takes a second to stop on SIGTERM, as a controller that
saves its weights does) and ``plant`` (creates ``run.mcap`` and runs until it is stopped,
so a run never ends by itself). Scoring is replaced by writing ``report.md``.
Environment: ``STAND_IN_LOG`` (each process appends "NAME RUN started|stopped") and
``STAND_IN_ID`` (in every project's name, so the test finds exactly its processes).

``python reproduce_stand_in.py slow LOG NAME`` is the ``slow`` process itself.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path


def _append(log: str, line: str) -> None:
    with open(log, "a", encoding="utf-8") as fh:
        fh.write(line + "\n")


def _slow(log: str, name: str) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    _append(log, f"{name} started")
    stop.wait()
    time.sleep(1.0)  # the behaviour under test: a stop that takes a while
    _append(log, f"{name} stopped")
    return 0


def main(argv: list[str]) -> int:
    if argv[0] == "slow":
        return _slow(argv[1], argv[2])
    out, count = argv[0], int(argv[1])
    jobs = argv[2] if len(argv) > 2 else "1"
    from escher import cli
    from escher.services.experiment import cli as experiment_cli
    from escher.services.experiment import plan as plan_module
    from escher.services.experiment import stack as stack_module

    log, ident, py = os.environ["STAND_IN_LOG"], os.environ["STAND_IN_ID"], sys.executable
    real_plan = plan_module.plan

    def compose(run, run_dir, port, head, checkpoints, fps=30.0):
        slow = f"{py} {Path(__file__).resolve()} slow {log} 'slow {run.name}'"
        plant = (f"touch run.mcap && exec {py} {Path(__file__).resolve()} slow {log} "
                 f"'plant {run.name}'")
        return {"name": f"{ident}-{run.name.replace('_', '-')}",
                "x-escher": {"state_dir": stack_module.LAUNCHER},
                "services": {"slow": {"command": slow},
                             "plant": {"command": ["/bin/sh", "-c", plant], "depends_on": ["slow"]}}}

    def analyze(folder, wall_s=None):
        (Path(folder) / "report.md").write_text("a report\n")
        return {}

    plan_module.plan = lambda seed, quick=False, **variant: real_plan(seed, quick, **variant)[:count]
    stack_module.compose = compose
    experiment_cli.analyze_report = analyze
    return cli.main(["reproduce", "--quick", "--no-memory", "--out", out, "--port", "7447", "--jobs", jobs])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

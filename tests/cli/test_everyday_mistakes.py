"""Everyday mistakes get one line on stderr and a non-zero exit, never a traceback: an output
path that cannot be written, a folder given for a file, a number that is not finite, a
reader that goes away (``| head``), no router to talk to."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from escher_support import free_port

pytestmark = pytest.mark.system

REPO = Path(__file__).resolve().parents[2]
SAMPLE = str(REPO / "recordings" / "sample" / "sample.mcap")
KEY = "escher/head/plant/joints"

# {FILE}: an existing file; {DIR}: an existing folder; {UNDER}: a path below a file, which
# nobody (root included) can create; {TAKEN}: a folder named like an .mcap file; {ROUTER}:
# a router of the test's own (the recorder then would record, were its output not refused).
MISTAKES = {
    "reproduce --out FILE": ["reproduce", "--quick", "--out", "{FILE}"],
    "reproduce --out impossible": ["reproduce", "--quick", "--out", "{UNDER}"],
    "snapshot --out FILE": ["snapshot", "--stimulus", "fixed_light", "--out", "{FILE}"],
    "snapshot --out impossible": ["snapshot", "--stimulus", "fixed_light", "--out", "{UNDER}"],
    "schemas export FILE": ["schemas", "export", "{FILE}"],
    "schemas export impossible": ["schemas", "export", "{UNDER}"],
    "export -o DIR": ["export", SAMPLE, "--key", KEY, "--csv", "-o", "{DIR}"],
    "export -o impossible": ["export", SAMPLE, "--key", KEY, "--csv", "-o", "{UNDER}/x.csv"],
    "certs FILE": ["certs", "{FILE}"],
    "certs impossible": ["certs", "{UNDER}"],
    "record -o impossible": ["record", "-o", "{UNDER}/x.mcap", "--duration", "1", "--connect", "{ROUTER}"],
    "record -o DIR": ["record", "-o", "{TAKEN}", "--duration", "1", "--connect", "{ROUTER}"],
    "bench --out DIR": ["bench", "--quick", "--out", "{DIR}"],
    "bench --out impossible": ["bench", "--quick", "--out", "{UNDER}/results.json"],
    "config --set learning_rate=Infinity": ["config", "fel-tilt", "--set", "learning_rate=Infinity"],
}
# The reader of stdout goes away at once (`escher ... | head`): a quiet stop.
PIPES = {
    "export | head": ["export", SAMPLE, "--key", KEY, "--csv"],
    "info | head": ["info", SAMPLE],
    "topics | head": ["topics", "--window", "0.5", "--connect", "{ROUTER}"],
}


def _fill(args: list[str], tmp_path: Path, extra: dict[str, str]) -> list[str]:
    (tmp_path / "a-file").write_text("x")
    (tmp_path / "a-folder").mkdir(exist_ok=True)
    (tmp_path / "taken.mcap").mkdir(exist_ok=True)
    names = {"FILE": str(tmp_path / "a-file"), "DIR": str(tmp_path / "a-folder"),
             "UNDER": str(tmp_path / "a-file" / "below"), "TAKEN": str(tmp_path / "taken.mcap"),
             **extra}
    return [arg.format(**names) for arg in args]


def _escher(args: list[str], cwd: Path, close_stdout: bool = False) -> tuple[int, str]:
    proc = subprocess.Popen([sys.executable, "-m", "escher.cli", *args], cwd=cwd, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    if close_stdout:
        proc.stdout.close()
        err = proc.stderr.read()
    else:
        _, err = proc.communicate(timeout=120)
    return proc.wait(timeout=120), err


@pytest.mark.parametrize("case", [*MISTAKES, *PIPES])
def test_an_everyday_mistake_is_one_line_and_a_non_zero_exit(case, tmp_path, request):
    extra = {}
    if "{ROUTER}" in (MISTAKES.get(case) or PIPES[case]):
        extra["ROUTER"] = request.getfixturevalue("router").endpoint
    args = _fill(MISTAKES.get(case) or PIPES[case], tmp_path, extra)
    code, err = _escher(args, tmp_path, close_stdout=case in PIPES)
    assert "Traceback" not in err, err
    assert code != 0, err
    lines = err.strip().splitlines()
    if case in PIPES:
        assert lines == [] and code == 141, err  # as `cat | head`: nothing to say, SIGPIPE's code
    else:
        assert len(lines) == 1 and lines[0].startswith("escher "), err
    assert not (tmp_path / "a-file").is_dir() and (tmp_path / "a-file").read_text() == "x"


@pytest.mark.parametrize("args", [
    ["topics"], ["echo", "escher/head/clock", "-n", "1"], ["hz", "escher/head/clock"],
    ["config", "plant"], ["health", "escher/head/alive/plant"], ["snapshot", "--live"],
], ids=lambda a: a[0] if a[0] != "snapshot" else "snapshot --live")
def test_with_no_router_a_tool_names_the_endpoint_and_the_fix(args, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    code, err = _escher([*args, "--connect", endpoint], tmp_path)
    assert code != 0 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f"no router at {endpoint}" in lines[0] and "escher up deploy/head.yaml -d" in lines[0], err

"""Helpers for the launcher tests: a private port, head name and state dir per test.

Every test's stack runs in real subprocesses (``python -m escher.launch ...``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from collections.abc import Callable
from pathlib import Path

from escher_support import poll_until

from escher.launch.harness import free_port  # noqa: F401  (the one helper; tests import it from here)

CHILD = Path(__file__).with_name("child.py")


def wait_for(condition: Callable[[], object], timeout: float = 15.0, what: str = "") -> object:
    """Poll ``condition`` until it returns something truthy; fail the test on timeout."""
    return poll_until(condition, timeout, what or str(condition))


class StackRun:
    """One test's stack: its files, environment and a way to run ``escher``."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.port = free_port()
        self.head = f"t{uuid.uuid4().hex[:10]}"
        self.env = {**os.environ, "ESCHER_PORT": str(self.port), "ESCHER_HEAD": self.head,
                    "ESCHER_STATE_DIR": str(root / "state"), "CHILD": str(CHILD),
                    "PY": sys.executable, "WORK": str(root)}
        self.env.pop("ESCHER_CONNECT", None)
        self.env.pop("NO_COLOR", None)
        self.files: list[Path] = []

    def write(self, text: str, name: str = "stack.yaml") -> Path:
        path = self.root / name
        path.write_text(text, encoding="utf-8")
        self.files.append(path)
        return path

    def command(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "escher.launch", *args]

    def escher(self, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(self.command(*args), env=self.env, cwd=self.root, text=True,
                              capture_output=True, timeout=timeout, check=False)

    def popen(self, *args: str) -> subprocess.Popen[str]:
        return subprocess.Popen(self.command(*args), env=self.env, cwd=self.root, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)

    def ps(self, file: Path) -> dict[str, dict[str, object]]:
        done = self.escher("ps", str(file), "--json")
        assert done.returncode == 0, done.stderr
        return {row["name"]: row for row in json.loads(done.stdout)["services"]}

    def launcher_pid(self, file: Path) -> int:
        done = self.escher("ps", str(file), "--json")
        return int(json.loads(done.stdout)["launcher_pid"])

    def lines(self, name: str) -> list[str]:
        path = self.root / name
        return path.read_text().splitlines() if path.exists() else []

"""What the README's commands write stays out of git: their outputs are ignored (and a
secrets folder is refused inside a work tree: tests/deploy/test_secure.py)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

# A README command, and a file it writes (relative to where it is run: the checkout's root).
WRITES = {
    "escher snapshot --live": "snapshot/both.png",
    "escher view --png view/ --once": "view/left.png",
    "escher record -o run.mcap": "run.mcap",
    "escher schemas export schemas-out/": "schemas-out/escher.Frame.v1.json",
    "escher reproduce --quick": "reports/reproduce_20250101_000000/report.md",
    "escher up deploy/head.yaml -d": "deploy/.escher/checkpoints/head/fel-pan.npz",
}
OTHERS_IGNORED = ["recordings/escher_20250101_000000.mcap", "somewhere/else/take.mcap"]
KEPT = ["recordings/sample/sample.mcap", "recordings/README.md", "services/view/new_module.py",
        "services/plant/snapshot.py"]


def _ignored(path: str) -> bool:
    done = subprocess.run(["git", "-C", str(REPO), "check-ignore", "--no-index", "-q", path],
                          capture_output=True, timeout=30, check=False)
    assert done.returncode in (0, 1), done.stderr
    return done.returncode == 0


@pytest.mark.skipif(shutil.which("git") is None or not (REPO / ".git").exists(), reason="needs the git checkout")
def test_what_the_readme_commands_write_is_ignored_and_the_sources_are_not():
    readme = (REPO / "README.md").read_text()
    for command, path in WRITES.items():
        assert command in readme, f"the README no longer says {command!r}: update this table"
        assert _ignored(path), f"{path} (written by {command}) is not ignored by git"
    for path in OTHERS_IGNORED:
        assert _ignored(path), path
    for path in KEPT:
        assert not _ignored(path), f"{path} is ignored"

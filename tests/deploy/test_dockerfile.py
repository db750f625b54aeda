"""deploy/Dockerfile's image can be built: exactly the files its COPY lines name, taken from
a fresh clone (the tracked files), pip-install in a fresh virtual environment, and the
installed package is whole. No Docker daemon is needed: the build's one step that depends
on the project is ``pip install .`` on what was copied.

The venv is made with ``--system-site-packages`` and installed ``--no-deps`` (the
dependencies are this machine's, the project is the copied one); pip builds it in its own
isolated environment, as in the image, so this needs PyPI for setuptools (it skips,
saying so, when PyPI cannot be reached)."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path, PurePosixPath

import pytest

pytestmark = pytest.mark.system

REPO = Path(__file__).resolve().parents[2]
DOCKERFILE = REPO / "deploy" / "Dockerfile"


def instructions(text: str) -> list[list[str]]:
    """The Dockerfile's instructions as word lists (continuations joined, comments gone)."""
    lines, current = [], ""
    for raw in text.splitlines():
        line = raw.strip()
        if not current and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            current += line[:-1] + " "
            continue
        lines.append(shlex.split(current + line))
        current = ""
    return lines


def copies(text: str) -> list[tuple[list[str], str]]:
    """(sources, destination) of each COPY from the build context, destinations relative
    to the WORKDIR in force."""
    workdir, found = PurePosixPath("/"), []
    for words in instructions(text):
        kind, args = words[0].upper(), words[1:]
        if kind == "WORKDIR":
            workdir = workdir / args[0]
        elif kind == "COPY":
            if any(a.startswith("--from") for a in args):
                continue
            args = [a for a in args if not a.startswith("--")]
            found.append((args[:-1], str(workdir / args[-1])))
    return found


def tracked(folder: Path) -> list[Path]:
    """The files a fresh clone has under ``folder`` (relative to the repository)."""
    done = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z", "--", str(folder)],
                          capture_output=True, check=True)
    return [REPO / name for name in done.stdout.decode().split("\0") if name]


def assemble(context: Path, root: Path) -> Path:
    """Copy what the COPY lines name (Docker's rules: a folder's contents go into the
    destination) under ``root``; returns the image's folder of the first COPY."""
    first = None
    for sources, dest in copies(DOCKERFILE.read_text()):
        target = root / dest.lstrip("/")
        into_folder = dest.endswith("/") or len(sources) > 1
        first = first or (target if into_folder else target.parent)
        for source in sources:
            path = context / source
            assert path.exists(), f"COPY {source}: not in the build context"
            if path.is_dir():
                for file in tracked(path):
                    out = target / file.relative_to(path)
                    out.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(file, out)
            else:
                out = target / path.name if into_folder else target
                out.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, out)
    assert first is not None, "the Dockerfile copies nothing"
    return first


def test_the_copy_lines_are_read_as_docker_reads_them():
    text = "FROM x\nWORKDIR /opt/a\nCOPY a.toml b.py ./\nCOPY --chown=1 pkg \\\n  ./pkg\n" \
           "COPY --from=build /x /y\nWORKDIR sub\nCOPY c ./c\n"
    assert copies(text) == [(["a.toml", "b.py"], "/opt/a"), (["pkg"], "/opt/a/pkg"), (["c"], "/opt/a/sub/c")]


def test_the_files_the_dockerfile_copies_pip_install_in_a_fresh_venv(tmp_path):
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs the git checkout (a fresh clone's files are its tracked files)")
    project = assemble(REPO, tmp_path / "image")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    install = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--no-deps",
                              "--disable-pip-version-check", str(project)],
                             capture_output=True, text=True, env=env, cwd=tmp_path, timeout=900)
    if install.returncode != 0 and ("Could not find a version" in install.stderr or
                                    "NewConnectionError" in install.stderr + install.stdout):
        pytest.skip(f"PyPI unreachable for the build's setuptools: {install.stderr.strip()[-200:]}")
    assert install.returncode == 0, install.stdout[-3000:] + install.stderr[-3000:]
    site = subprocess.run([str(venv / "bin" / "python"), "-c", "import escher, sys; print(escher.__file__)"],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120, check=True)
    package = Path(site.stdout.strip()).parent
    assert package.is_relative_to(venv), f"imported the wrong escher: {package}"
    for part in ("cli.py", "services/plant/service.py", "schemas/messages.py", "benchmarks/cli.py",
                 "services/experiment/stability.yaml", "py.typed"):
        assert (package / part).is_file(), f"the installed package lacks {part}"
    run = subprocess.run([str(venv / "bin" / "escher"), "run", "--help"], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=120)
    assert run.returncode == 0 and "plant" in run.stdout, run.stdout + run.stderr

"""``escher run plant --driver MODULE:FACTORY``: a head's driver from another package, checked
against the driver seam with ``--check-driver`` before it runs (and moves hardware)."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import plug_drivers
import pytest

from escher.check import check_service
from escher.errors import ConfigError
from escher.services.plant import service
from escher.services.plant.spec import SPEC

HERE = Path(__file__).resolve().parent


def _args(*flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    service.add_arguments(parser)
    return parser.parse_args(list(flags))


def test_the_plant_runs_the_driver_a_stack_names():
    plug_drivers.BUILT.clear()
    report = check_service(SPEC, [*SPEC.check_args, "--driver", "plug_drivers:counting"])
    assert report.ok, str(report)
    assert plug_drivers.BUILT == ["smooth_light"] and report.published.get("plant/joints") == 3


@pytest.mark.parametrize(("reference", "message"), [
    ("plug_drivers", "expected module:ATTRIBUTE"),
    ("no_such_module:make", "cannot load"),
    ("plug_drivers:NOT_CALLABLE", "not a callable factory"),
])
def test_a_driver_that_cannot_be_loaded_is_one_line(reference: str, message: str):
    with pytest.raises(ConfigError, match=message):
        service.check_arguments(_args("--driver", reference))


@pytest.mark.parametrize(("factory", "code", "said"), [
    ("plug_drivers:counting", 0, "conforms"),
    ("plug_drivers:unclipped", 1, "beyond the range was applied"),
])
def test_check_driver_says_whether_a_driver_conforms_before_it_runs(factory: str, code: int, said: str):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([sys.executable, "-m", "escher.cli", "run", "plant", "--driver", factory, "--check-driver"],
                          env=env, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == code, done.stdout + done.stderr
    assert said in done.stdout + done.stderr

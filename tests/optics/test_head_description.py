"""The head description file: ESCHeR's defaults, the shipped variants, and bad files in one line."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml
from escher_support import escher_command

from escher.services.optics import (
    HeadConfig,
    HeadDescription,
    HeadFileError,
    LensModel,
    load_head,
    resolve_head,
)

HEADS = Path(__file__).resolve().parents[2] / "deploy" / "heads"
VARIANTS = sorted(p for p in HEADS.glob("*.yaml") if p.name != "escher.yaml")


def test_the_shipped_escher_head_is_exactly_the_code_defaults():
    described = load_head(HEADS / "escher.yaml")
    assert described == HeadDescription()
    assert described.lens == LensModel() and described.head == HeadConfig()
    # Every field is spelled out, so the file documents the defaults.
    spelled = yaml.safe_load((HEADS / "escher.yaml").read_text())
    assert set(spelled["lens"]) == set(LensModel.model_fields)
    assert set(spelled["head"]) == set(HeadConfig.model_fields)


def test_an_empty_file_is_escher_and_json_reads_as_yaml_does(tmp_path):
    (tmp_path / "empty.yaml").write_text("")
    assert load_head(tmp_path / "empty.yaml") == HeadDescription()
    variant = load_head(VARIANTS[0])
    (tmp_path / "v.json").write_text(variant.model_dump_json(indent=1))
    assert load_head(tmp_path / "v.json") == variant


@pytest.mark.parametrize("path", VARIANTS, ids=lambda p: p.stem)
def test_each_shipped_variant_differs_from_escher_within_the_plausible_range(path):
    """Issue 14's range of plausible heads: magnification 5–9, fovea edge 2–4°, 20° at
    110–170 px, baseline 0.06–0.14 m, eye speeds 400–900 °/s."""
    d = load_head(path)
    assert d != HeadDescription() and d.name == path.stem
    assert 5 <= d.lens.magnification <= 9
    assert 2 <= d.lens.theta0_deg <= 4
    assert d.lens.theta1_deg == 20 and 110 <= d.lens.r_theta1_px <= 170
    assert 0.06 <= d.head.baseline <= 0.14
    for eye in ("vergence_left", "vergence_right"):
        assert 400 <= d.head.limits[eye].max_speed_deg_s <= 900


@pytest.mark.parametrize("text, field", [
    ("lens:\n  magnification: 0.5\n", "lens.magnification: Input should be greater than 1"),
    ("head:\n  baseline: 0.1\n  limitz: {}\n", "head.limitz: Extra inputs are not permitted"),
    ("lenz: {}\n", "lenz: Extra inputs are not permitted"),
    ("lens:\n  theta0_deg: 30\n", "lens: Value error, lens angles must satisfy theta0 < theta1 < theta_max"),
    ("head:\n  limits:\n    pan: {lower_deg: -9, upper_deg: 9, max_speed_deg_s: 1, max_torque_nm: 1}\n",
     "head: Value error, limits must name exactly the joints"),
    ("head:\n  baseline: wide\n", "head.baseline: Input should be a valid number"),
    ("lens: [1\n", "not valid YAML: expected ',' or ']'"),
    ("- 1\n- 2\n", "expected a mapping with name, lens and head, got a list"),
])
def test_a_bad_file_is_one_line_naming_the_file_and_the_field(tmp_path, text, field):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(HeadFileError) as caught:
        load_head(path)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"head file {path}: ") and field in message, message


def test_a_missing_file_and_bad_json_are_one_line_too(tmp_path):
    with pytest.raises(HeadFileError, match=r"^head file .*nothere\.yaml: does not exist$"):
        load_head(tmp_path / "nothere.yaml")
    (tmp_path / "bad.json").write_text('{"lens": {"magnification": }')
    with pytest.raises(HeadFileError, match=r"bad\.json: not valid JSON: Expecting value: line 1"):
        load_head(tmp_path / "bad.json")


def test_a_head_is_named_by_path_relative_to_a_base_or_inline(tmp_path):
    (tmp_path / "mine.yaml").write_text("name: mine\nhead: {baseline: 0.08}\n")
    by_path = resolve_head("mine.yaml", base=tmp_path)
    assert by_path.name == "mine" and by_path.head.baseline == 0.08
    assert resolve_head(by_path) is by_path
    assert resolve_head(None) == HeadDescription()


@pytest.mark.system  # starts each service's process
@pytest.mark.parametrize("service, extra", [("plant", []), ("vision", []), ("oracle", ["--joint", "pan"])])
def test_the_cli_refuses_a_bad_head_file_in_one_line_with_exit_code_2(tmp_path, service, extra):
    """Before any bus is opened (no router needed): one line naming the file and the field."""
    path = tmp_path / "bad.yaml"
    path.write_text("head:\n  baseline: -0.1\n")
    done = subprocess.run(escher_command("run", service, *extra, "--head-file", str(path),
                                         "--connect", "tcp/127.0.0.1:9"),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    # (importing pybullet prints its build banner; that is not ours)
    lines = [line for line in done.stderr.splitlines() if not line.startswith("pybullet build time")]
    assert lines == [f"escher run {service}: head file {path}: head.baseline: Input should be greater than 0"]

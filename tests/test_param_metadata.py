"""Parameter metadata from one source (the parameter table and the schema's ranges): `flightstack params --json`
in QGroundControl's schema, `--markdown` as the README's table, and the README holds exactly that table."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.config.param_metadata import MARKDOWN_HEADER, markdown, param_metadata, qgc_json

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


@pytest.fixture(scope="module")
def metas():
    return param_metadata(load_config(QUAD))


def test_the_readme_table_is_generated_from_the_metadata(metas):
    text = (ROOT / "README.md").read_text()
    start = text.index(MARKDOWN_HEADER)
    end = text.find("\n\n", start)
    assert text[start:(len(text) - 1 if end < 0 else end) + 1] == markdown(metas)


def test_the_params_command_prints_the_same_table_and_qgc_json(tmp_path):
    args = [sys.executable, "-m", "flightstack", "params", "--config", str(QUAD), "--no-params"]
    md = subprocess.run(args + ["--markdown"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    js = subprocess.run(args + ["--json"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert md.returncode == 0 and js.returncode == 0, (md.stderr, js.stderr)
    metas = param_metadata(load_config(QUAD))
    assert md.stdout == markdown(metas)
    doc = json.loads(js.stdout)
    assert doc == qgc_json(metas)


def test_the_json_follows_qgcs_schema_and_the_schema_ranges(metas):
    """QGC drops a parameter's metadata when a key has the wrong JSON type; version must be 1."""
    doc = qgc_json(metas)
    assert doc["version"] == 1 and len(doc["parameters"]) == len(metas) > 150
    for e in doc["parameters"]:
        assert e["type"] == "Float" and isinstance(e["name"], str) and isinstance(e["longDesc"], str)
        for key in ("min", "max", "default"):
            assert key not in e or (isinstance(e[key], (int, float)) and not isinstance(e[key], bool)
                                    and math.isfinite(e[key])), (e["name"], key)
        assert isinstance(e["rebootRequired"], bool)
        if "min" in e and "max" in e:
            assert e["min"] <= e["default"] <= e["max"], e
    by = {e["name"]: e for e in doc["parameters"]}
    assert by["POS_TILTMAX_DEG"]["units"] == "deg" and by["POS_TILTMAX_DEG"]["default"] == 30  # YAML units
    assert by["ATT_R_KP1"]["min"] == 0.001 and by["ATT_R_KP1"]["rebootRequired"] is False
    assert [v["description"] for v in by["ATT_CTRL"]["values"]] == ["ftsmc", "pid", "asmc"]
    assert "(exclusive)" in by["ATT_R_ALPHA"]["longDesc"]
    assert by["PWM_DISARM_US"]["longDesc"].endswith("read-only over MAVLink: set it in the YAML") or \
        "read-only" in by["PWM_DISARM_US"]["longDesc"]

"""The packaged copies (flightstack/data, for a non-editable install) are the files in config/ and systemd/."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_packaged_defaults_match_the_sources():
    data = ROOT / "flightstack" / "data"
    for src in ("config/quad.yaml", "config/hexa_x.yaml", "config/nominal.yaml", "systemd/flightstack.service"):
        packaged = data / Path(src).name
        assert packaged.read_bytes() == (ROOT / src).read_bytes(), f"copy {src} to {packaged}"


def test_readme_documents_every_mavlink_parameter():
    from flightstack.config import config_to_dict, load_config
    from flightstack.config.params_table import loader_key
    from flightstack.mavlink.params import build_table

    readme = (ROOT / "README.md").read_text()
    for spec in build_table(config_to_dict(load_config(ROOT / "config" / "quad.yaml"))):
        assert f"| `{spec.name}` | `{loader_key(spec.path)}` | {spec.apply} |" in readme, spec.name

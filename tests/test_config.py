"""The YAML loader: types, units, ranges, overlays, and that every problem is reported at once with its key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from flightstack.tools.cli import main
from flightstack.config import ConfigError, config_to_dict, load_config

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"
HEXA = ROOT / "config" / "hexa_x.yaml"


def write(tmp_path: Path, name: str, data) -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def base() -> dict:
    return yaml.safe_load(QUAD.read_text())


def test_quad_yaml_loads_with_paper_values_in_si():
    cfg = load_config(QUAD)
    v = cfg.vehicle
    assert v.mass_kg == 1.2 and v.thrust_max_n == 5.4 and len(v.motors) == 4
    # Table 1 ratios: L/Ixx = L/Iyy = 5.07, C/Izz = 2.34
    arm = max(abs(c) for m in v.motors for c in m.position_m)
    assert arm / v.inertia_kgm2[0] == pytest.approx(5.07, rel=1e-3)
    assert arm / v.inertia_kgm2[1] == pytest.approx(5.07, rel=1e-3)
    assert v.yaw_moment_m / v.inertia_kgm2[2] == pytest.approx(2.34, rel=1e-3)
    assert cfg.loops.attitude_hz == 200 and cfg.loops.position_hz == 120
    # Table 2 gains
    r = cfg.control.attitude.ftsmc.roll
    assert (r.kp1, r.alpha, r.kp2, r.ki, r.kd, r.beta) == (6, 1, 10, 0.5, 0.2, 0.9)
    x = cfg.control.position.ftsmc.x
    assert (x.kp1, x.alpha, x.kp2, x.ki, x.kd, x.beta) == (0.8, 0.8, 4, 0.1, 0.4, 0.7)
    assert cfg.control.attitude.pid.roll.kp2 == 9.5
    # degrees converted once, in the loader
    assert cfg.control.position.max_tilt_rad == pytest.approx(math.radians(30.0))
    assert cfg.sim.ground.crash_tilt_rad == pytest.approx(math.radians(60.0))
    # Table 1 centre-of-mass offsets
    assert cfg.sim.plant.com_roll_z == 12.28 and cfg.sim.plant.com_pitch_x == -0.16


def test_hexa_overlay_changes_the_frame_only():
    cfg = load_config([QUAD, HEXA])
    assert len(cfg.vehicle.motors) == 6
    assert cfg.control.attitude.ftsmc.roll.kp1 == 6.0  # kept from the base file


def test_every_problem_is_reported_with_file_key_expected_and_found(tmp_path):
    d = base()
    d["control"]["attitude"]["ftsmc"]["roll"]["beta"] = 1.5       # exponent outside (0, 1]
    d["control"]["position"]["ftsmc"]["z"]["kp2"] = -4.0          # negative gain
    d["vehicle"]["thrust_max_n"] = 0.0                   # F_max <= 0
    d["estimator"]["kp"] = float("nan")                  # NaN
    d["imu"]["dlpf_cfg"] = "two"                         # wrong type
    d["mocap"]["prot"] = 14580                           # unknown key
    del d["loops"]["position_hz"]                        # missing key
    p = write(tmp_path, "broken.yaml", d)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    problems = ei.value.problems
    text = "\n".join(problems)
    for key in ("control.attitude.ftsmc.roll.beta", "control.position.ftsmc.z.kp2", "vehicle.thrust_max_n", "estimator.kp",
                "imu.dlpf_cfg", "mocap.prot", "loops.position_hz"):
        assert key in text, key
    assert len(problems) >= 7
    for line in problems:
        assert line.startswith(str(p)), line
        assert "expected" in line and "found" in line
    assert any("1.5" in line for line in problems if "roll.beta" in line)


def test_overlay_errors_name_the_overlay_file(tmp_path):
    over = write(tmp_path, "tweak.yaml", {"control": {"attitude": {"ftsmc": {"pitch": {"kd": "x"}}}}})
    with pytest.raises(ConfigError) as ei:
        load_config([QUAD, over])
    (line,) = ei.value.problems
    assert line.startswith(str(over)) and "control.attitude.ftsmc.pitch.kd" in line


def test_overlay_overrides_only_its_keys(tmp_path):
    over = write(tmp_path, "tweak.yaml", {"control": {"attitude": {"ftsmc": {"roll": {"kp2": 12.0}}}}})
    cfg = load_config([QUAD, over])
    assert cfg.control.attitude.ftsmc.roll.kp2 == 12.0
    assert cfg.control.attitude.ftsmc.roll.kp1 == 6.0
    assert cfg.control.attitude.ftsmc.pitch.kp2 == 10.0


def test_rank_deficient_geometry_is_refused(tmp_path):
    d = base()
    for m in d["vehicle"]["motors"]:
        m["spin"] = "ccw"  # no yaw authority: Lambda of (3a) has rank 3
    p = write(tmp_path, "samespin.yaml", d)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert any("vehicle.motors" in line and "rank" in line for line in ei.value.problems)


def test_fractional_alpha_needs_a_band(tmp_path):
    d = base()
    d["control"]["position"]["ftsmc"]["x"]["band"] = 0.0  # alpha 0.8 < 1: p' singular at 0 without the band
    p = write(tmp_path, "noband.yaml", d)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert any("control.position.ftsmc.x" in line for line in ei.value.problems)


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    p = tmp_path / "syntax.yaml"
    p.write_text("vehicle:\n  mass_kg: [1.2\n")
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert str(p) in ei.value.problems[0] and "line" in ei.value.problems[0]


def test_round_trip_to_yaml_units():
    cfg = load_config(QUAD)
    d = config_to_dict(cfg)
    assert d["control"]["position"]["max_tilt_deg"] == pytest.approx(30.0)
    assert d == config_to_dict(load_config(QUAD))


def test_check_config_cli_exit_codes(tmp_path, capsys):
    assert main(["check-config", str(QUAD)]) == 0
    assert "4 motors" in capsys.readouterr().out
    d = base()
    d["control"]["attitude"]["ftsmc"]["yaw"]["alpha"] = 0.0
    d["vehicle"]["mass_kg"] = "heavy"
    p = write(tmp_path, "bad.yaml", d)
    assert main(["check-config", str(p)]) == 2
    err = capsys.readouterr().err
    assert "control.attitude.ftsmc.yaw.alpha" in err and "vehicle.mass_kg" in err
    assert "Traceback" not in err


# ----------------------------------------------------------------------------------- the symmetric gains layout


def old_layout() -> dict:
    """quad.yaml as it was before the finite-time gains moved under `ftsmc` (directly at control.<loop>.<axis>)."""
    d = base()
    for loop in ("attitude", "position"):
        section = d["control"][loop]
        section.update(section.pop("ftsmc"))
    return d


def test_every_controller_kind_has_its_gains_under_its_own_key():
    """GIVEN quad.yaml THEN control.<loop> holds one key per controller kind, each with the loop's three axes."""
    from flightstack.control.kinds import CONTROLLER_KINDS

    control = base()["control"]
    for loop, axes in (("attitude", {"roll", "pitch", "yaw"}), ("position", {"x", "y", "z"})):
        for kind in CONTROLLER_KINDS:
            assert set(control[loop][kind]) == axes, (loop, kind)
        assert not axes & set(control[loop]), f"gains directly under control.{loop}"


def test_a_base_file_of_the_old_layout_names_the_new_keys(tmp_path):
    """GIVEN a full file with the finite-time gains at control.attitude.roll (the old layout) WHEN loaded THEN one
    problem per moved key, each naming where it goes now, and no second problem about the missing ftsmc key."""
    p = write(tmp_path, "old.yaml", old_layout())
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    problems = ei.value.problems
    assert len(problems) == 6, problems
    for old, new in (("control.attitude.roll", "control.attitude.ftsmc.roll"),
                     ("control.position.z", "control.position.ftsmc.z")):
        (line,) = [line for line in problems if f": {old}: " in line]
        assert line.startswith(f"{p}: {old}: expected {new} (") and "earlier layout" in line, line
    assert not any("required" in line for line in problems)


def test_an_overlay_of_the_old_layout_is_refused_naming_the_new_key(tmp_path):
    """GIVEN quad.yaml and an overlay that tunes control.attitude.roll.kp1 (old layout) THEN exactly one problem,
    naming the overlay and control.attitude.ftsmc.roll; the value is not silently ignored."""
    over = write(tmp_path, "tuned.yaml", {"control": {"attitude": {"roll": {"kp1": 6.5}}}})
    with pytest.raises(ConfigError) as ei:
        load_config([QUAD, over])
    (line,) = ei.value.problems
    assert line.startswith(f"{over}: control.attitude.roll: expected control.attitude.ftsmc.roll ")


def test_a_saved_parameter_overlay_of_the_old_layout_stops_check_config_with_the_new_key(tmp_path, capsys):
    """GIVEN the parameter overlay a ground station saved before the move (control.position.x) WHEN check-config
    loads the vehicle's files THEN exit 2 with the new key in one line, no traceback."""
    d = base()
    d["mavlink"]["params_overlay"] = "params.yaml"
    cfg_file = write(tmp_path, "quad.yaml", d)
    write(tmp_path, "params.yaml", {"control": {"position": {"x": {"kp1": 0.9}}}})
    assert main(["check-config", str(cfg_file)]) == 2
    err = capsys.readouterr().err
    assert "control.position.x: expected control.position.ftsmc.x" in err and "Traceback" not in err


def test_the_finite_time_parameter_names_did_not_change():
    """ATT_R_KP1 / POS_Z_BAND keep meaning the finite-time roll kp1 / z band (a GCS's saved files still apply)."""
    from flightstack.config.params_table import build_table

    cfg = load_config(QUAD)
    table = {p.name: p.path for p in build_table(config_to_dict(cfg))}
    assert table["ATT_R_KP1"] == ("control", "attitude", "ftsmc", "roll", "kp1")
    assert table["POS_Z_BAND"] == ("control", "position", "ftsmc", "z", "band")
    assert table["ATT_PID_Y_KD"] == ("control", "attitude", "pid", "yaw", "kd")

"""YAML <-> MAVLink parameters: the table, validation through the loader, the armed lock, atomic persistence."""

from __future__ import annotations

import math
import os
import shutil
import struct
from pathlib import Path

import pytest

from flightstack.config import ConfigError, config_to_dict, load_config
from flightstack.mavlink.params import (
    REAL32,
    ParamStore,
    Rejection,
    ValidatedSet,
    build_table,
    float32_shortest,
    load_config_with_overlay,
    overlay_path_for,
    write_atomic,
)

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_config(QUAD)


@pytest.fixture
def store(cfg, tmp_path):
    return ParamStore(cfg, tmp_path / "params.yaml")


def test_table_names_are_mavlink_safe_unique_and_cover_every_gain(cfg):
    """GIVEN the paper's quad THEN every name is upper-case, <= 15 chars (param_id is char[16]: a 16-byte id is
    then always a truncation), unique, and every gain of every loop/axis/controller kind is a parameter (Table 2
    gains: 7 FTSMC, 4 PID, 5 ASMC per axis)."""
    table = build_table(config_to_dict(cfg))
    names = [p.name for p in table]
    assert len(set(names)) == len(names)
    assert all(len(n) <= 15 and n == n.upper() and n.isascii() for n in names), [n for n in names if len(n) > 15]
    assert {"MIS_TKO_ALT_M", "MIS_SPEED_MPS", "MIS_LND_SPD_MPS"} <= set(names)  # the GCS source's limits
    paths = {p.path for p in table}
    for loop, axes in (("attitude", ("roll", "pitch", "yaw")), ("position", ("x", "y", "z"))):
        for axis in axes:
            for key in ("kp1", "alpha", "kp2", "ki", "kd", "beta", "band"):
                assert ("control", loop, "ftsmc", axis, key) in paths
            for key in ("kp1", "kp2", "ki", "kd"):
                assert ("control", loop, "pid", axis, key) in paths
            for key in ("lam", "eta", "k0", "gamma", "phi"):
                assert ("control", loop, "asmc", axis, key) in paths
    # limits, timeouts and rates are there too
    for name in ("ATT_TRQ_MAX_NM", "POS_TILTMAX_DEG", "LOOP_ATT_HZ", "PWM_MIN_US", "MOC_TIMEOUT_S",
                 "MAV_OB_TMOUT_S", "MOT4_SPIN", "ATT_ASMC_R_GAM", "SAF_PA_MOCAGE_S"):
        assert name in names


def test_values_are_the_yaml_values_in_yaml_units(store):
    """GIVEN quad.yaml (Table 2: attitude F-time K_P1 = 6, beta = 0.9; max_tilt_deg 30; 200 Hz)
    THEN the parameters carry those numbers, degrees where the YAML key says _deg, enums as their index."""
    assert store.value_by_name("ATT_R_KP1") == 6.0
    assert store.value_by_name("ATT_R_BETA") == 0.9
    assert math.isclose(store.value_by_name("POS_TILTMAX_DEG"), 30.0, rel_tol=1e-12)
    assert store.value_by_name("LOOP_ATT_HZ") == 200.0
    assert store.value_by_name("ATT_CTRL") == 0.0  # ftsmc
    assert store.value_by_name("MOT1_SPIN") == 1.0 and store.value_by_name("MOT2_SPIN") == -1.0  # ccw, cw


def test_a_gain_change_validates_commits_and_persists_so_a_restart_sees_it(cfg, tmp_path):
    """GIVEN a copy of quad.yaml with params_overlay next to it WHEN ATT_R_KP1 is set to 6.5 THEN the new Config
    has it, the overlay holds only that key, and a fresh load with the overlay (a restart) has 6.5."""
    base = tmp_path / "quad.yaml"
    shutil.copy(QUAD, base)
    cfg = load_config(base)
    overlay = overlay_path_for(cfg)
    assert overlay == tmp_path / "params.yaml"
    store = ParamStore(cfg, overlay)
    result = store.set("ATT_R_KP1", 6.5)
    assert isinstance(result, ValidatedSet)
    assert result.cfg.control.attitude.ftsmc.roll.kp1 == 6.5
    assert store.cfg.control.attitude.ftsmc.pitch.kp1 == 6.0  # only that axis
    store.save(store.snapshot()[1])
    restarted = load_config_with_overlay([base])
    assert restarted.control.attitude.ftsmc.roll.kp1 == 6.5
    assert restarted.control.attitude.ftsmc.pitch.kp1 == 6.0
    # a second set keeps the first one in the file
    assert isinstance(store.set("POS_Z_KI", 0.2), ValidatedSet)
    store.save(store.snapshot()[1])
    restarted = load_config_with_overlay([base])
    assert (restarted.control.attitude.ftsmc.roll.kp1, restarted.control.position.ftsmc.z.ki) == (6.5, 0.2)


def test_the_estimator_and_safety_keys_named_later_are_appended_settable_and_persist(cfg, tmp_path):
    """GIVEN the table WHEN the estimator's observer keys, the mocap delay (PX4's EKF2_EV_DELAY) and the later
    safety keys are looked up THEN they sit after every earlier parameter (a client's index -> name mapping of the
    earlier table stays right), carry the YAML values, and a set validates against the loader's range, persists,
    and a restart sees it; the boolean delay compensation is a 0/1 enum that refuses 2."""
    base = tmp_path / "quad.yaml"
    shutil.copy(QUAD, base)
    cfg = load_config(base)
    table = build_table(config_to_dict(cfg))
    names = [p.name for p in table]
    later = ["EST_TILT_GAIN", "EST_MOC_DELAY_S", "EST_VEL_ZETA", "EST_VEL_BTAU_S", "EST_VEL_BMAX", "EST_DELAY_COMP",
             "SAF_PA_MOCLAT_S", "SAF_OUT_FAILS", "SAF_DEGR_TILT"]
    assert min(names.index(n) for n in later) > names.index("MIS_OB_LAND_S")  # appended after the last earlier one
    store = ParamStore(cfg, overlay_path_for(cfg))
    assert store.value_by_name("EST_VEL_ZETA") == cfg.estimator.velocity_damping
    assert store.value_by_name("EST_MOC_DELAY_S") == float32_shortest(cfg.estimator.mocap_latency_s)
    assert store.value_by_name("EST_DELAY_COMP") == float(cfg.estimator.mocap_delay_compensation)
    assert isinstance(store.set("EST_MOC_DELAY_S", 0.5), Rejection)  # the loader's 0-0.1 s
    assert isinstance(store.set("EST_DELAY_COMP", 2.0), Rejection)
    assert isinstance(store.set("SAF_OUT_FAILS", 2.5), Rejection)  # an integer
    for name, value in (("EST_MOC_DELAY_S", 0.012), ("EST_DELAY_COMP", 1.0), ("EST_VEL_BTAU_S", 3.0),
                        ("SAF_OUT_FAILS", 12.0)):
        assert isinstance(store.set(name, value), ValidatedSet), name
    store.save(store.snapshot()[1])
    again = load_config_with_overlay([base])
    assert (again.estimator.mocap_latency_s, again.estimator.mocap_delay_compensation,
            again.estimator.velocity_bias_tau_s, again.safety.output_max_consecutive_failures) == (0.012, True, 3.0, 12)


def test_the_overlay_keeps_keys_it_already_had(cfg, tmp_path):
    """GIVEN an overlay written by hand with an estimator gain WHEN a parameter is set THEN that key survives."""
    overlay = tmp_path / "params.yaml"
    overlay.write_text("estimator:\n  kp: 1.5\n")
    store = ParamStore(load_config([QUAD, overlay]), overlay)
    assert store.value_by_name("EST_KP") == 1.5
    store.set("POS_X_KP1", 0.9)
    store.save(store.snapshot()[1])
    again = load_config([QUAD, overlay])
    assert again.estimator.kp == 1.5 and again.control.position.ftsmc.x.kp1 == 0.9


@pytest.mark.parametrize("name, value, fragment", [
    ("ATT_R_BETA", 1.5, "<= 1"),  # gains.py / config: 0 < beta <= 1 (finite-time proof needs e < 1, (15))
    ("ATT_R_ALPHA", 0.0, "> 0"),
    ("POS_U1_MIN", 17.0, "u1_max_mps2"),  # a cross-key rule of the loader: u1_min < u1_max
    ("LOOP_POS_HZ", 300.0, "attitude_hz"),  # position loop not faster than the attitude loop
    ("ATT_CTRL", 5.0, "expected one of"),  # enum index out of range
    ("IMU_CAL_N", 400.5, "integer"),
])
def test_bad_values_are_refused_with_the_name_and_the_rule(store, name, value, fragment):
    """GIVEN a value the loader rejects WHEN set THEN the set is refused, the reason names the parameter and the
    rule, and the current value is unchanged."""
    before = store.value_by_name(name)
    result = store.set(name, value)
    assert isinstance(result, Rejection)
    assert result.reason.startswith(name) and fragment in result.reason
    assert store.value_by_name(name) == before
    assert store.revision == 0


def test_non_finite_wrong_type_and_unknown_names_are_refused(store):
    assert isinstance(store.set("ATT_R_KP1", math.nan), Rejection)
    assert isinstance(store.set("ATT_R_KP1", math.inf), Rejection)
    r = store.set("ATT_R_KP1", 7.0, param_type=6)  # INT32
    assert isinstance(r, Rejection) and "REAL32" in r.reason
    r = store.set("NO_SUCH_PARAM", 1.0)
    assert isinstance(r, Rejection) and r.index == -1
    assert store.value_by_name("ATT_R_KP1") == 6.0


def test_locked_parameters_are_refused_while_armed_but_gains_are_not(store):
    """GIVEN the vehicle armed THEN loop rates, motor geometry, the PWM rate and the geofence are refused (a fence
    widened to 1e6 m in the air would remove the containment the flight was armed with); gains pass."""
    for name, value in (("LOOP_ATT_HZ", 250.0), ("MOT1_X", 0.3), ("PWM_RATE_HZ", 300.0), ("SAF_GF_MAX_X", 1e6),
                        ("SAF_GF_MIN_Y", -1e6), ("SAF_GF_MAX_Z", 3.5)):
        r = store.check(name, value, REAL32, armed=True)
        assert isinstance(r, Rejection) and "armed" in r.reason, name
    assert store.value_by_name("SAF_GF_MAX_X") == 4.0 and store.revision == 0
    assert not isinstance(store.check("ATT_R_KP1", 6.5, REAL32, armed=True), Rejection)
    # disarmed, the same locked values go through the loader
    assert isinstance(store.set("PWM_RATE_HZ", 300.0, armed=False), ValidatedSet)
    assert isinstance(store.set("SAF_GF_MAX_Z", 3.5, armed=False), ValidatedSet)
    assert store.cfg.safety.geofence_max_m[2] == 3.5


@pytest.mark.parametrize("armed", [False, True])
def test_output_pulses_are_never_settable_over_mavlink(store, tmp_path, armed):
    """The attack: PARAM_SET PWM_MIN_US = 1899 then PWM_DISARM_US = 1899 while disarmed, persisted, and the next
    start writes 1899 us from the first PWM open. THEN both (and PWM_MAX_US) are refused, armed or not, with a
    reason naming the YAML key; they stay readable with their YAML values; nothing is committed or saved."""
    for name, key in (("PWM_MIN_US", "output.pulse_min_us"), ("PWM_DISARM_US", "output.disarmed_pulse_us"),
                      ("PWM_MAX_US", "output.pulse_max_us")):
        before = store.value_by_name(name)
        r = store.set(name, 1899.0, armed=armed)
        assert isinstance(r, Rejection) and r.index == store.index_of(name)
        assert "read-only" in r.reason and key in r.reason and r.reason.startswith(name)
        assert store.value_by_name(name) == before
    assert (store.value_by_name("PWM_MIN_US"), store.value_by_name("PWM_DISARM_US")) == (1100.0, 1000.0)
    assert store.revision == 0 and store.snapshot()[1] == {}
    store.save(store.snapshot()[1])
    assert load_config([QUAD, tmp_path / "params.yaml"]).output.disarmed_pulse_us == 1000.0


@pytest.mark.parametrize("text, key", [
    ("output:\n  disarmed_pulse_us: 1000.0\n  pulse_min_us: 1100.0\n", "output.disarmed_pulse_us"),  # old overlay
    ("output:\n  pulse_max_us: 1900.0\n", "output.pulse_max_us"),
    ("mavlink:\n  gcs_system_ids: [66]\n", "mavlink.gcs_system_ids"),  # a hand edit: not a parameter at all
])
def test_an_overlay_with_keys_mavlink_may_not_set_is_refused_at_load(tmp_path, text, key):
    """GIVEN an overlay next to the base file that holds a key MAVLink may not set (values the loader itself
    accepts, so only this rule can refuse them) THEN loading the configuration with its overlay fails naming the
    file and the key, and so does building a parameter store on it (which would re-persist the key); an overlay
    with parameter keys only loads."""
    base = tmp_path / "quad.yaml"
    shutil.copy(QUAD, base)
    overlay = tmp_path / "params.yaml"
    overlay.write_text("control:\n  attitude:\n    ftsmc:\n      roll: {kp1: 6.5}\n" + text)
    with pytest.raises(ConfigError) as err:
        load_config_with_overlay([base])
    assert any(p.startswith(f"{overlay}: {key}: expected only keys that MAVLink may set") for p in err.value.problems)
    assert not any(": control." in p for p in err.value.problems)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config_with_overlay([base, overlay])  # the systemd unit passes it with --optional-config
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        ParamStore(load_config(base), overlay)
    overlay.write_text("control:\n  attitude:\n    ftsmc:\n      roll: {kp1: 6.5}\nvehicle:\n  inertia_kgm2: [0.01, 0.01, 0.02]\n")
    assert load_config_with_overlay([base]).control.attitude.ftsmc.roll.kp1 == 6.5


def test_a_name_that_fills_all_16_bytes_is_refused_as_a_truncation(store):
    """pymavlink cuts a 17-character name to 16: SAF_PA_MOC_AGE_SX would arrive as the old 16-character name of
    another parameter. No name is 16 long any more, and a 16-character id is refused as a likely truncation."""
    r = store.set("SAF_PA_MOC_AGE_S", 1.0)
    assert isinstance(r, Rejection) and "name too long: truncated?" in r.reason and r.index == -1
    assert store.revision == 0


def test_float32_values_are_stored_as_their_shortest_decimal(store):
    """GIVEN a client that sends 0.7 as a float32 (0.699999988...) THEN the YAML gets 0.7, which encodes to the
    same float32 (the echo a client compares with is identical)."""
    f32 = struct.unpack("<f", struct.pack("<f", 0.7))[0]
    assert f32 != 0.7 and float32_shortest(f32) == 0.7
    store.set("POS_X_BETA", f32)
    assert store.cfg.control.position.ftsmc.x.beta == 0.7
    assert "beta: 0.7\n" in store.overlay_text()


def test_list_valued_keys_are_written_whole(store, tmp_path):
    """GIVEN a set of one motor coordinate THEN the overlay holds the whole motors list (lists replace on merge),
    so the file alone rebuilds a valid configuration."""
    assert isinstance(store.set("MOT1_X", 0.28), ValidatedSet)
    store.save(store.snapshot()[1])
    again = load_config([QUAD, tmp_path / "params.yaml"])
    assert again.vehicle.motors[0].position_m == (0.28, 0.0)
    assert [m.channel for m in again.vehicle.motors] == [0, 1, 2, 3]


def test_write_atomic_replaces_and_leaves_no_temp_file(tmp_path):
    """GIVEN an existing file WHEN replaced THEN a reader sees the whole new text and no temp file remains."""
    target = tmp_path / "params.yaml"
    target.write_text("old: 1\n")
    write_atomic(target, "new: 2\n")
    assert target.read_text() == "new: 2\n"
    assert os.listdir(tmp_path) == ["params.yaml"]


def test_the_readme_parameter_table_is_the_table(cfg):
    """The README's parameter table lists every parameter of the quad, in index order, with its YAML key and how
    it applies (so a rename or a lock shows up there)."""
    from flightstack.config.param_metadata import MARKDOWN_HEADER
    from flightstack.config.params_table import loader_key

    readme = (QUAD.parents[1] / "README.md").read_text().splitlines()
    start = readme.index(MARKDOWN_HEADER) + 2
    rows = []
    for line in readme[start:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows.append((cells[0].split("`")[1], cells[1].strip("`"), cells[2]))
    table = build_table(config_to_dict(cfg))
    assert rows == [(p.name, loader_key(p.path), p.apply) for p in table]

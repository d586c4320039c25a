"""Every README command, given bad input, ends in one clear line and exit 2: never a traceback, nothing flown.

The invocations run in-process through `flightstack.tools.cli.main` (an exception escaping it fails the test, as
a traceback would reach the user); argparse's own refusals (usage + one error line) count as one message."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightstack.tools.cli import EXIT_CODES_TEXT, FAULT_KINDS, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
QUAD = str(ROOT / "config" / "quad.yaml")


def _files(tmp: Path) -> dict[str, str]:
    bad_mission = tmp / "bad-mission.yaml"
    bad_mission.write_text("mission:\n  - takeoff: {altitude_m: 1.0}\n  - goto: {position_m: [1, 0, 1], speed: 3}\n"
                           "  - hold: {}\n  - fly: {}\n")
    far = tmp / "far.yaml"
    far.write_text("mission:\n  - takeoff: {}\n  - goto: {position_m: [50, 0, 1]}\n  - land: {}\n")
    dup = tmp / "dup.yaml"
    dup.write_text("loops:\n  attitude_hz: 200\n  attitude_hz: 100\n")
    not_a_log = tmp / "notalog.json"
    not_a_log.write_text('{"format": "something else"}')
    broken = tmp / "broken.json"
    broken.write_text('{"format": "flightstack-log", "version": 1, "streams": {"attitude": {}}}')
    from flightstack.io.flightlog import FlightLogWriter

    log = tmp / "empty"
    FlightLogWriter(log, 4).open().close()
    a_dir = tmp / "adir"
    a_dir.mkdir()
    return {"BAD_MISSION": str(bad_mission), "FAR": str(far), "DUP": str(dup), "NOTALOG": str(not_a_log),
            "DIR": str(a_dir), "BROKEN": str(broken), "LOG": str(log), "MISSING": str(tmp / "missing" / "x"), "TMP": str(tmp)}


#: (argv with placeholders, a fragment the one-line message must contain)
BAD = [
    ("gains from-pid --kp1 1 --kp2 1 --ki 1 --kd 1 --alpha 0.9", "band must be > 0"),
    ("gains from-pid --kp1 1 --kp2 1 --ki 1", "--kd"),
    ("gains reach-time --loop attitude --axis q", "--axis"),
    ("gains reach-time --loop attitude --axis roll", "--error-deg"),
    ("gains reach-time --loop attitude --axis roll --error-deg nan", "--error-deg"),
    ("gains reach-time --loop attitude --axis roll --error-deg 30 --delta -1", "--delta"),
    ("gains reach-time --loop attitude --axis roll --error-deg 1e308", "within +/-180"),
    ("gains reach-time --loop position --axis x --error-m 1e6", "within +/-1000"),
    ("experiment all --seeds 100000", "--seeds: expected 1..1000"),
    ("experiment all --jobs 9999", "--jobs: expected 1.."),
    ("experiment all --seed -3", "--seed: expected 0.."),
    ("campaign config/campaigns/com-wind.yaml --workers 9999", "--workers: expected 1.."),
    ("campaign config/campaigns/com-wind.yaml --dask-local 9999", "--dask-local: expected 1.."),
    ("sitl --lockstep --fault torque@3:1:nan", "-100 to 100"),
    ("sitl --lockstep --fault mocap-loss@3:nan", "finite seconds"),
    ("gains from-pid --kp1 1 --kp2 1 --ki 1 --kd 1 --beta 1.5", "--beta"),
    ("install --prefix {NOTALOG} --dry-run", "--prefix"),
    ("experiment roll-nominal --plots {NOTALOG}", "--plots"),
    ("plot {MISSING}", "no such flight log"),
    ("plot {NOTALOG}", "not a flightstack-log"),
    ("log info {MISSING}", "no such flight log"),
    ("log info {BROKEN}", "streams.attitude: expected"),
    ("log export {BROKEN} --ulog", "streams.attitude: expected"),
    ("log export {LOG} --ulog --out {MISSING}/x.ulg", "does not exist"),
    ("log export {MISSING} --ulog", "no such flight log"),
    ("log export {NOTALOG}", "--ulog"),
    ("log list {MISSING}", "no such logs directory"),
    ("check-config {MISSING}", "cannot read"),
    ("check-config {DUP}", "duplicate key"),
    ("sitl --lockstep --mission {BAD_MISSION}", "key 'speed'"),
    ("sitl --lockstep --mission {FAR}", "outside the geofence"),
    ("sitl --lockstep --mission nowhere", "unknown mission"),
    ("sitl --lockstep --fault bogus@1", "KIND@T"),
    ("sitl --lockstep --fault mocap-loss@-1", "T >= 0"),
    ("sitl --lockstep --plot x.png", "--plot needs --log"),
    ("sitl --lockstep --log {DIR} --plot x.jpg", "expected a .png, .pdf or .svg"),
    ("plot {NOTALOG} --out x.gif", "expected a .png, .pdf or .svg"),
    ("sitl --lockstep --duration -1", "--duration"),
    ("sitl --lockstep --seed x", "--seed"),
    ("sitl --lockstep --json {MISSING}.json", "--json"),
    ("sitl --lockstep --log {NOTALOG}", "--log"),
    ("sitl --lockstep --config {DUP}", "duplicate key"),
    ("run --mission {BAD_MISSION}", "key 'speed'"),
    ("run --log-max-mb 0", "--log-max-mb"),
    ("bench nothing", "invalid choice"),
    ("bench control --seconds -5", "--seconds"),
    ("bench plant --runs 0", "--runs"),
    ("bench --runs -1", "--runs"),
    ("bench --runs many", "--runs"),
    ("experiment nope", "unknown scenario"),
    ("experiment roll-nominal --seeds 0", "--seeds"),
    ("experiment roll-nominal --jobs 0", "--jobs"),
    ("tune --loop attitude --budget 0", "--budget"),
    ("tune --loop attitude --target-settling -1", "--target-settling"),
    ("tune --loop sideways", "invalid choice"),
    ("selftest --seconds -1", "--seconds"),
    ("esc-calibrate --dry-run --min-us 5000", "pulse_min_us"),
    ("nonsense", "invalid choice"),
]


@pytest.mark.parametrize("argv, fragment", BAD, ids=[b[0].split(" {")[0] for b in BAD])
def test_bad_input_is_one_line_and_exit_2(argv: str, fragment: str, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    files = _files(tmp_path)
    args = [a.format(**files) for a in argv.split()]
    try:
        code = main(args)
    except SystemExit as exc:  # argparse refuses with exit 2 after its usage and one error line
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 2, (argv, out, err)
    assert "Traceback" not in err and "Traceback" not in out
    lines = [line for line in err.splitlines() if line.strip()]
    message = [line for line in lines if not line.startswith(("usage:", " ")) or "error" in line]
    assert message, (argv, err)
    assert fragment in err, (argv, err)
    assert "flight log:" not in out  # nothing flew


def test_version_and_the_exit_codes_in_help(capsys) -> None:
    from flightstack import __version__

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"flightstack {__version__}"
    text = build_parser().format_help()
    for code in ("0 ", "1 ", "2 ", "3 ", "130", "141"):
        assert f"  {code}" in text
    assert "landed under control" in EXIT_CODES_TEXT
    readme = (ROOT / "README.md").read_text()
    assert "landed under control" in readme and "--version" in readme


def test_version_matches_the_package_metadata() -> None:
    import tomllib

    from flightstack import __version__

    with open(ROOT / "pyproject.toml", "rb") as f:
        assert tomllib.load(f)["project"]["version"] == __version__


def test_fault_help_names_every_kind_the_world_knows() -> None:
    from sim.world.faults import KINDS

    assert sorted(FAULT_KINDS) == sorted(KINDS)
    sitl = build_parser()._subparsers._group_actions[0].choices["sitl"]
    text = "".join(sitl.format_help().split())  # argparse wraps at hyphens
    assert [k for k in KINDS if k not in text] == []


def test_esc_calibrate_dry_run_needs_no_terminal(capsys, monkeypatch) -> None:
    import io
    import sys

    monkeypatch.setattr(sys, "stdin", io.StringIO(""))  # no terminal: input() would raise EOFError
    assert main(["esc-calibrate", "--dry-run", "--config", QUAD]) == 0
    out = capsys.readouterr().out
    assert "dry run: assumed confirmed" in out and "aborted" not in out


def test_selftest_json_prints_json_even_without_a_bus(capsys) -> None:
    import json

    code = main(["selftest", "--json", "--config", QUAD, "--seconds", "1"])
    out = capsys.readouterr().out
    assert code == 1  # no /dev/i2c-1 on the test machine
    assert json.loads(out)["verdict"] == "FAIL"


def test_check_config_names_the_overlay_that_broke_a_rule_across_keys(tmp_path: Path, capsys) -> None:
    # alpha < 1 needs a band B > 0 (4a): quad.yaml sets the band, the overlay the alpha (and a band of 0)
    overlay = tmp_path / "overlay.yaml"
    overlay.write_text("control:\n  attitude:\n    ftsmc:\n      roll:\n        alpha: 0.5\n        band: 0\n")
    assert main(["check-config", QUAD, str(overlay)]) == 2
    err = capsys.readouterr().err
    assert f"{overlay}: control.attitude.ftsmc.roll:" in err and "quad.yaml:" not in err


def test_from_pid_says_when_beta_leaves_the_finite_time_guarantee(capsys) -> None:
    import yaml

    base = ["gains", "from-pid", "--kp1", "3", "--kp2", "9.5", "--ki", "3.7", "--kd", "0"]
    assert main(base) == 0
    out = capsys.readouterr().out
    assert "no finite-time guarantee" in out
    yaml.safe_load(out)  # still a valid overlay (the note is a comment)
    assert main(base + ["--beta", "0.9"]) == 0
    assert "no finite-time guarantee" not in capsys.readouterr().out

"""Monte Carlo campaigns (sim/campaign/, `flightstack campaign`): a small campaign on the local executor, the same
on a real Dask LocalCluster with identical records, an interrupted campaign resumed to the same result, a worker
process that dies mid-run, a bad campaign file rejected with every problem named.

The campaigns here are tiny: a short hover (take off to 1 m, hold 1 s, land: about 5 s simulated, ~0.5 s of
wall time each) in two cells and two seeds.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flightstack.tools.cli import main
from sim.campaign.aggregate import aggregate, mean_ci, t975, wilson
from sim.campaign.engine import job, ordered, run_campaign
from sim.campaign.executors import Failure, LocalExecutor
from sim.campaign.flight import fly
from sim.campaign.spec import CampaignError, load_campaign
from sim.campaign.store import ResultStore
from sim.campaign.sweep import cells, expand, fingerprint

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "tests" / "data" / "campaigns" / "short-hover.yaml"
PLAIN = {"timing"}  # the only part of a record that may differ between two flights of one run


def write_campaign(d: Path, seeds: int = 2, extra: str = "") -> Path:
    p = d / "tiny.yaml"
    p.write_text(f"""name: tiny
base: {ROOT / 'config' / 'quad.yaml'}
mission: {MISSION}
faults: ["wind-gust@1.5:1:3"]
sweep:
  list:   # both loops on one kind: PID attitude under the finite-time position loop does not hover (check-config)
    - {{control.attitude.controller: ftsmc, control.position.controller: ftsmc}}
    - {{control.attitude.controller: pid, control.position.controller: pid}}
  random: {{n: 1, seed: 3, axes: {{sim.mocap.latency_s: {{uniform: [0.0, 0.01]}}, faults.0.arg: {{choice: [2, 4]}}}}}}
seeds: {seeds}
{extra}""")
    return p


def plain(records: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in r.items() if k not in PLAIN} for r in records), key=lambda r: r["run_id"])


def campaign_records(path: Path, out: Path, executor) -> list[dict]:
    camp = load_campaign(path)
    store = ResultStore(out, camp.name, fingerprint(camp))
    try:
        outcome = run_campaign(camp, executor, store, progress=False)
    finally:
        store.close()
        executor.close()
    assert outcome.flown == outcome.total and not outcome.lost
    return ordered(camp, ResultStore(out, camp.name, fingerprint(camp)))


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """The tiny campaign on the local executor in this process (1 worker): (campaign file, records)."""
    d = tmp_path_factory.mktemp("campaign")
    path = write_campaign(d)
    return path, campaign_records(path, d / "local1", LocalExecutor(1))


def test_a_small_campaign_flies_every_run_on_the_local_executor(local_run):
    """GIVEN 2 cells x 2 seeds WHEN flown locally THEN one record per run, each a finished flight whose metrics
    were measured, the swept values and the fault's drawn strength applied."""
    path, records = local_run
    camp = load_campaign(path)
    assert len(records) == len(expand(camp)) == 4
    assert {r["params"]["control.attitude.controller"] for r in records} == {"ftsmc", "pid"}
    for r in records:
        assert r["error"] is None, r["error"]
        m = r["metrics"]
        assert m["stop_reason"] == "mission finished" and m["ok"] and not m["crashed"]
        assert 0.0 < m["track_hold_mean_m"] < 0.5 and m["att_ticks"] > 500
        assert r["params"]["faults.0.arg"] in (2, 4)
    # Different seeds are different flights; the same seed in the other controller's cell too.
    assert len({r["metrics"]["track_hold_mean_m"] for r in records}) == 4


def test_flights_are_the_same_on_two_local_workers(local_run, tmp_path):
    """GIVEN the campaign WHEN flown by a local pool of 2 processes THEN the records equal those of 1 worker."""
    path, records = local_run
    assert plain(campaign_records(path, tmp_path / "local2", LocalExecutor(2))) == plain(records)


def test_flights_are_the_same_on_a_dask_local_cluster(local_run, tmp_path, capsys):
    """GIVEN a real Dask LocalCluster of 2 worker processes WHEN `flightstack campaign --scheduler ADDRESS` flies
    the campaign on it THEN its records are identical to the local ones, flown by the cluster's worker processes
    (needs the cluster extra)."""
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    path, records = local_run
    out = tmp_path / "dask"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        code = main(["campaign", str(path), "--out", str(out), "--scheduler", cluster.scheduler_address,
                     "--quiet", "--no-plots"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"dask {cluster.scheduler_address} x2" in err
    camp = load_campaign(path)
    dask_records = ordered(camp, ResultStore(out, camp.name, fingerprint(camp)))
    assert plain(dask_records) == plain(records)
    assert os.getpid() not in {int(r["timing"]["worker"].rsplit(":", 1)[1]) for r in dask_records}


def test_an_interrupted_campaign_resumes_to_the_same_result(local_run, tmp_path):
    """GIVEN `flightstack campaign` stopped by Ctrl-C (SIGINT) after its first record, and a record torn by a
    crash mid-write WHEN the same command runs again THEN it flies only the runs missing, and the records equal
    those of an uninterrupted campaign (none lost, none twice)."""
    path, records = local_run
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "flightstack", "campaign", str(path), "--out", str(out), "--workers", "1",
           "--no-plots", "--quiet"]
    # (the child may inherit SIGINT ignored — a test run started as a background job of a non-interactive shell —:
    # the command installs its own handler, so the signal still stops it; before, it ran to its end, exit 0)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = out / "results.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and len(results.read_text().splitlines()) >= 2:  # the header and one record
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "resumes" in err
    held = len(results.read_text().splitlines()) - 1
    assert 1 <= held < 4
    with open(results, "a") as f:
        f.write('{"run_id": "cut sho')  # the machine went down mid-write
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"{4 - held} flown now, {held} held before" in done.stderr
    camp = load_campaign(path)
    store = ResultStore(out, camp.name, fingerprint(camp))
    assert store.torn == 0  # repaired on the resume
    assert plain(ordered(camp, store)) == plain(records)
    assert len(results.read_text().splitlines()) == 1 + 4


def _die_once(item: tuple[str, int]) -> int:
    """A task whose worker process dies the first time it runs item 2 (os._exit: no exception, no cleanup)."""
    marker, i = item
    if i == 2 and not os.path.exists(marker):
        Path(marker).write_text("died")
        os._exit(17)
    return i * i


def test_a_worker_process_that_dies_loses_and_duplicates_nothing(tmp_path):
    """GIVEN a local pool whose worker process dies mid-item WHEN the items run THEN every item's result comes back
    exactly once (the pool is started again for what had not come back)."""
    marker = str(tmp_path / "marker")
    results = list(LocalExecutor(2).imap_unordered(_die_once, [(marker, i) for i in range(6)]))
    assert os.path.exists(marker)
    assert sorted(i for i, _ in results) == list(range(6))
    assert all(r == i * i for i, r in results)


def _always_dies(item: int) -> int:
    os._exit(3)


def test_a_task_that_always_kills_its_worker_is_a_failure_not_a_hang():
    """GIVEN a task that kills every worker it runs on WHEN run THEN its item comes back as a Failure."""
    results = list(LocalExecutor(2, restarts=1).imap_unordered(_always_dies, [1, 2]))
    assert sorted(i for i, _ in results) == [0, 1] and all(isinstance(r, Failure) for _, r in results)


def test_the_worst_seed_command_reproduces_that_flight(local_run, capsys):
    """GIVEN the aggregation's worst seed WHEN its printed command runs THEN it flies the same flight: the same
    metrics as the stored record."""
    path, records = local_run
    camp = load_campaign(path)
    worst = aggregate(camp, records)[0]["worst"][0]
    argv = worst["command"].split()[1:]
    assert argv[:3] == ["campaign", str(path), "--replay"]
    code = main(argv)
    out = capsys.readouterr().out
    assert code == 0
    metrics = json.loads(out[out.index("{"):])
    assert metrics == next(r for r in records if r["run_id"] == worst["run_id"])["metrics"]


def test_the_command_prints_the_table_and_writes_summary_and_plots(local_run, tmp_path, capsys):
    """GIVEN a campaign held in --out WHEN the command runs THEN nothing flies again (all held), and the table,
    summary.json, a plot per swept axis and the Parquet table are written."""
    pytest.importorskip("matplotlib")
    path, records = local_run
    out = tmp_path / "cmd"
    camp = load_campaign(path)
    store = ResultStore(out, camp.name, fingerprint(camp))
    for r in records:
        store.add(r)
    store.close()
    args = ["campaign", str(path), "--out", str(out), "--workers", "1", "--quiet"]
    if _has("pyarrow"):
        args.append("--parquet")
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "0 flown now, 4 held before" in captured.err
    assert "track_hold_mean_m" in captured.out and "--replay" in captured.out
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary) == 2 and all(c["runs"] == 2 for c in summary)
    for key in camp.swept_keys:
        assert (out / f"axis-{key}.png").stat().st_size > 1000
    if _has("pyarrow"):
        import pyarrow.parquet as pq

        table = pq.read_table(out / "results.parquet")
        assert table.num_rows == 4 and "metric.track_hold_mean_m" in table.column_names


def _has(module: str) -> bool:
    try:
        __import__(module)
    except ImportError:
        return False
    return True


def test_a_store_of_another_campaign_is_not_resumed(local_run, tmp_path):
    """GIVEN results of a campaign WHEN a campaign with another mission time-out uses the same --out THEN it is
    refused (its records are of other flights), in one line, exit 2."""
    path, records = local_run
    out = tmp_path / "other"
    camp = load_campaign(path)
    ResultStore(out, camp.name, fingerprint(camp)).close()
    changed = write_campaign(tmp_path, extra="timeout_s: 30\n")
    proc = subprocess.run([sys.executable, "-m", "flightstack", "campaign", str(changed), "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "another campaign" in proc.stderr and "Traceback" not in proc.stderr


BAD = """name: bad
base: {base}
mission: no-such-mission
duration_s: -1
seeds: [1, 1]
faults: ["wind-gust@x", 7]
colour: blue
sweep:
  grid:
    control.attitude.controller: [ftsmc, bang-bang]
    sim.plant.no_such_key: [1.0]
    sim.mocap.latency_s: 0.01
    sim.mocap.dropout_prob: [0.0, 1.5]
  random: {{n: 0, axes: {{sim.mocap.rate_hz: {{uniform: [200, 100]}}}}}}
  list: [{{faults.3.t_s: 2.0}}]
  spiral: {{}}
"""


def test_a_bad_campaign_file_names_every_problem(tmp_path):
    """GIVEN a campaign file with a dozen problems WHEN loaded THEN each is named with the file, the key, what
    was expected and what was found; and the command says them all and exits 2 without a traceback."""
    p = tmp_path / "bad.yaml"
    p.write_text(BAD.format(base=ROOT / "config" / "quad.yaml"))
    with pytest.raises(CampaignError) as info:
        load_campaign(p)
    problems = info.value.problems
    expected = {
        "mission": "no-such-mission",
        "duration_s": "-1",
        "seeds": "distinct seeds",
        "faults.0": "wind-gust@x",
        "faults.1": "7",
        "colour": "colour",
        "sweep.grid.control.attitude.controller": "bang-bang",
        "sweep.grid.sim.plant.no_such_key": "no key sim.plant.no_such_key",
        "sweep.grid.sim.mocap.latency_s": "0.01",
        "sweep.grid.sim.mocap.dropout_prob": "1.5",
        "sweep.random.n": "0",
        "sweep.random.axes.sim.mocap.rate_hz.uniform": "200",
        "sweep.list.0.faults.3.t_s": "faults.3.t_s",
        "sweep.spiral": "spiral",
    }
    for key, found in expected.items():
        hits = [line for line in problems if line.startswith(f"{p}: {key}") and found in line]
        assert hits, f"no problem for {key} (found {found}) in:\n" + "\n".join(problems)
        assert all("expected" in line for line in hits)
    proc = subprocess.run([sys.executable, "-m", "flightstack", "campaign", str(p)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"campaign file error ({len(problems)} problems)" in proc.stderr
    assert not (Path.cwd() / "campaign-results" / "bad").exists()


def test_the_shipped_campaign_is_valid_and_expands_as_documented():
    """GIVEN config/campaigns/com-wind.yaml WHEN checked THEN it is 2 controllers x 3 CoM x 3 wind cells, each
    with its seeds, and every run id is distinct."""
    camp = load_campaign(ROOT / "config" / "campaigns" / "com-wind.yaml")
    assert camp.n_cells == 18 and len(cells(camp)) == 18
    runs = expand(camp)
    assert len(runs) == 18 * len(camp.seeds) and len({r.run_id for r in runs}) == len(runs)
    assert main(["campaign", str(ROOT / "config" / "campaigns" / "com-wind.yaml"), "--check"]) == 0


def test_run_ids_depend_on_parameters_and_seed_only(tmp_path):
    """GIVEN the same campaign written twice, once with its points in another order WHEN expanded THEN every
    run keeps its id (the store recognises it), and a random sample is the same on every expansion."""
    a = load_campaign(write_campaign(tmp_path))
    (tmp_path / "b").mkdir()
    ftsmc = "    - {control.attitude.controller: ftsmc, control.position.controller: ftsmc}\n"
    pid = "    - {control.attitude.controller: pid, control.position.controller: pid}\n"
    text = write_campaign(tmp_path / "b").read_text().replace(ftsmc + pid, pid + ftsmc)
    (tmp_path / "b" / "tiny.yaml").write_text(text)
    b = load_campaign(tmp_path / "b" / "tiny.yaml")
    assert {r.run_id: r for r in expand(a)} == {r.run_id: r for r in expand(b)}
    assert [r.run_id for r in expand(a)] != [r.run_id for r in expand(b)]  # the order is the file's


def test_intervals():
    """Student's t interval of three values; the Wilson interval of 0/10 and 10/10 stays inside [0, 1] and is
    not empty (a normal interval would collapse to one point)."""
    ci = mean_ci([1.0, 2.0, 3.0])
    assert ci["mean"] == 2.0 and ci["sd"] == 1.0
    assert ci["hi"] - ci["mean"] == pytest.approx(4.303 / 3**0.5)
    assert t975(200) == pytest.approx(1.972, abs=1e-3)
    assert mean_ci([])["mean"] is None and mean_ci([5.0])["lo"] == 5.0
    zero, ten = wilson(0, 10), wilson(10, 10)
    assert zero["lo"] == 0.0 and 0.2 < zero["hi"] < 0.35
    assert ten["hi"] == 1.0 and 0.65 < ten["lo"] < 0.8


def test_a_flight_that_raises_is_a_record_with_its_error(local_run):
    """GIVEN a run whose random draw makes the configuration invalid WHEN flown THEN the record carries the
    error in one line and no metrics; the aggregation counts its mission as failed."""
    path, records = local_run
    camp = load_campaign(path)
    run = expand(camp)[0]
    bad = run.__class__(run.cell_id, "x" * 12, (("sim.mocap.dropout_prob", 2.0),), run.seed)
    rec = fly(job(camp, bad))
    assert rec["metrics"] == {} and rec["error"].startswith("configuration: ")
    assert "sim.mocap.dropout_prob" in rec["error"] and "\n" not in rec["error"]
    cell = aggregate(camp, [rec])[0]
    assert cell["errors"] == 1 and cell["rates"]["mission_failed"]["rate"] == 1.0


def test_progress_says_runs_rate_eta_and_failures():
    """GIVEN 4 runs, 1 held from before WHEN two more end, one failed THEN each stderr line says done/total, the
    rate, the ETA and the failures so far."""
    import io

    from sim.campaign.engine import Progress

    stream = io.StringIO()
    bar = Progress(4, already=1, stream=stream)
    bar.update({"metrics": {"ok": True}, "error": None})
    bar.update({"metrics": {}, "error": "ValueError: x"}, "[ValueError: x]")
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("2/4 runs") and "failures 0" in lines[0]
    assert lines[1].startswith("3/4 runs") and "failures 1" in lines[1] and "[ValueError: x]" in lines[1]
    assert all("flights/min" in ln and "ETA " in ln for ln in lines)


def test_a_dask_worker_lost_mid_run_loses_and_duplicates_nothing(tmp_path):
    """GIVEN a Dask LocalCluster whose worker process dies mid-item (os._exit) WHEN the items run THEN Dask reruns
    that item on a worker and every result comes back exactly once (needs the cluster extra)."""
    pytest.importorskip("distributed")
    import cloudpickle

    from sim.campaign.executors import DaskExecutor

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers need not import this test module
    marker = str(tmp_path / "marker")
    ex = DaskExecutor(None, 2)
    try:
        results = list(ex.imap_unordered(_die_once, [(marker, i) for i in range(6)]))
    finally:
        ex.close()
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert os.path.exists(marker)
    assert sorted(i for i, _ in results) == list(range(6))
    assert all(r == i * i for i, r in results)


@pytest.mark.slow
def test_bench_campaign_measures_every_executor_on_the_same_records():
    """`flightstack bench campaign`'s figures: each executor's flights/min and overhead, records identical."""
    pytest.importorskip("distributed")
    from flightstack.config import load_config
    from sim.campaign.bench import bench_campaign

    out = bench_campaign(load_config(ROOT / "config" / "quad.yaml"), flights=2, repeats=1)
    assert out["records_identical"] is True and out["flights"] == 2
    for name in ("local_1", "local_2", "dask_local_2"):
        assert out[name]["flights_per_min"] > 0 and out[name]["wall_s"] > 0


def test_log_true_writes_each_flights_log_under_its_run_id(tmp_path):
    """GIVEN `log: true` WHEN one run flies (--limit 1) THEN its flight log is in DIR/logs/RUN_ID/, loadable, and
    the other run is left for the next command."""
    from flightstack.io.flightlog import load_log

    path = write_campaign(tmp_path, seeds=1, extra="log: true\n")
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "1", "--limit", "1", "--quiet",
                 "--no-plots"]) == 0
    (run_id,) = [p.name for p in (out / "logs").iterdir()]
    assert run_id == expand(load_campaign(path))[0].run_id
    (header,) = (out / "logs" / run_id).glob("*.json")
    log = load_log(str(header)[: -len(".json")])
    assert log["attitude"].size > 500


def test_swept_keys_are_named_by_their_shortest_distinct_suffix():
    """GIVEN swept keys whose last parts collide (both loops' controller) THEN the table, the worst-seed labels and
    the plots name them by the shortest suffix no other key ends with; the others by their last part."""
    from sim.campaign.aggregate import short_names

    keys = ["control.attitude.controller", "control.position.controller", "sim.plant.com_roll_z",
            "vehicle.motors.0.position_m.0"]
    assert short_names(keys) == {"control.attitude.controller": "attitude.controller",
                                 "control.position.controller": "position.controller",
                                 "sim.plant.com_roll_z": "com_roll_z", "vehicle.motors.0.position_m.0": "position_m.0"}
    assert short_names(["a.x", "b.a.x"]) == {"a.x": "a.x", "b.a.x": "b.a.x"}

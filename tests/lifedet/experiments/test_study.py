"""`lifedet study robustness` (lifedet/experiments/study/, backends.py, verify/study.py):
identical rows on one process, a local pool and a real local Dask cluster; a worker killed
mid-study loses nothing; zero uncertainty reproduces the nominal model exactly; Ctrl-C leaves a
valid partial study that --resume completes without recomputing finished draws; a row that
fails its digest never enters a summary; every study file is read through the guarded reader
and a bad one exits 2 naming it; a policy that never declares goes through every output with
its unbounded bound written "inf".

Small on purpose (a loaded 2-core machine): four quick properties, 200 episodes × 40 steps."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from lifedet import mission as M
from lifedet.cli import main
from lifedet.errors import InputError
from lifedet.experiments import backends as BK
from lifedet.experiments import study as ST
from lifedet.policy import open_policy
from verify.specs import open_specs
from verify.study import draw_verifier

SPECS = """
[[property]]
id = "feasible-actions-reachable"
kind = "feasible_actions"
scope = "reachable"
severity = "critical"

[[property]]
id = "declares-eventually"
kind = "declares_eventually"
scope = "reachable"
severity = "critical"

[[property]]
id = "misclassification-5pct"
kind = "misclassification_bound"
scope = "reachable"
severity = "major"
epsilon = 0.05

[[property]]
id = "evidence-before-declaration-resets"
kind = "evidence_before_declaration"
scope = "resets"
severity = "major"
min_outcomes = 1
"""
SIZE = ["--episodes", "200", "--steps", "40"]
FILES = ST.FILES


def _rows(out: Path) -> list[ST.DrawRow]:
    """The usable rows of the study in `out` (digests checked)."""
    folder = ST.StudyFolder(out)
    return folder.rows(folder.manifest())


def _nominal(out: Path) -> ST.DrawRow:
    folder = ST.StudyFolder(out)
    return folder.nominal(folder.manifest())


@pytest.fixture(scope="module")
def setup(tmp_path_factory, solved_072):
    d = tmp_path_factory.mktemp("study")
    mission, model, _, policy = solved_072
    pol = d / "p072.npz"
    policy.save(pol)
    specs = d / "specs.toml"
    specs.write_text(SPECS)
    return d, pol, specs, mission, model, policy


def _inputs(setup, draws: int = 4, mission=None, **kw) -> ST.StudyInputs:
    _, _, specs, m, model, policy = setup
    cfg = ST.StudyConfig(draws=draws, episodes=200, steps=40, **kw)
    return ST.inputs(policy, m if mission is None else mission, model.likelihoods,
                     draw_verifier(specs), cfg)


def _files(out: Path) -> dict[str, bytes]:
    return {name: (out / name).read_bytes() for name in FILES}


def _cli(setup, out: Path, *extra: str) -> list[str]:
    _, pol, specs, *_ = setup
    return [sys.executable, "-m", "lifedet", "study", "robustness", str(pol), str(specs), *SIZE,
            "--out", str(out), "--quiet", *extra]


@pytest.fixture(scope="module")
def one_process(setup):
    out = setup[0] / "jobs1"
    res = ST.run(_inputs(setup), str(setup[1]), out, jobs=1, quiet=True)
    return out, res


def test_a_study_writes_rows_summary_and_figures(one_process, setup):
    out, res = one_process
    files = _files(out)
    rows = [json.loads(x) for x in files[ST.ROWS_JSONL].decode().splitlines()]
    assert [r["draw"] for r in rows] == [0, 1, 2, 3]
    csv_lines = files[ST.ROWS_CSV].decode().splitlines()
    assert len(csv_lines) == 5 and "misclassification-5pct" in csv_lines[0]
    s = res.summary
    assert s.complete and s.draws_done == 4 and res.computed == 4 and res.resumed == 0
    by_id = {p.id: p for p in s.properties}
    assert by_id["evidence-before-declaration-resets"].nominal == "VIOLATED"  # λ = 0.72 at volume ≥ 25
    assert by_id["evidence-before-declaration-resets"].violated.k == 4
    assert by_id["feasible-actions-reachable"].violated.k == 0
    assert by_id["feasible-actions-reachable"].violated.hi < 0.5  # a Wilson interval, not [0, 1]
    assert by_id["misclassification-5pct"].upper is not None
    assert s.fnr.n == 4 and s.fnr.nominal is not None and s.divergence.minimum > 0
    assert ST.load_summary(out) == s  # the summary as data, from the folder alone
    assert json.loads(files[ST.SUMMARY_JSON]) == json.loads(json.dumps(s.to_dict()))
    assert "evidence-before-declaration-resets" in files[ST.SUMMARY_TXT].decode()
    assert files[ST.FIG_RATES].startswith(b"<?xml") and files[ST.FIG_FAILURES].startswith(b"<?xml")
    nominal = _nominal(out)
    assert nominal.draw == ST.NOMINAL and nominal.model_fingerprint == setup[4].fingerprint
    # every row carries the digest of its content and of this study's identity
    assert json.loads(files[ST.MANIFEST])["identity"] == ST.identity(_inputs(setup))
    assert all(len(r["digest"]) == 64 for r in rows)


def test_a_local_pool_gives_the_same_bytes(one_process, setup):
    out = setup[0] / "jobs2"
    ST.run(_inputs(setup), str(setup[1]), out, jobs=2, quiet=True)
    assert _files(out) == _files(one_process[0])


def test_zero_uncertainty_reproduces_the_nominal_model(setup, tmp_path):
    text = setup[3].text
    zero = M.loads(text[:text.index("\n[uncertainty]")] + "\n[uncertainty]\n", source="<zero>")
    res = ST.run(_inputs(setup, draws=2, mission=zero, resolve=True), str(setup[1]), tmp_path,
                 jobs=1, quiet=True)
    nominal = _nominal(tmp_path)
    rows = _rows(tmp_path)
    assert len(rows) == 2
    for r in rows:
        assert r.fixed == nominal.fixed and r.properties == nominal.properties
        assert r.model_fingerprint == nominal.model_fingerprint and r.divergence == 0.0
        assert r.prior_biotic == nominal.prior_biotic
        assert r.resolved == r.fixed  # re-solving the nominal model gives the fixed policy back
    assert not res.summary.failing and res.summary.price_of_robustness.maximum == 0.0


def test_resume_refuses_another_study_and_fresh_runs_refuse_a_full_folder(one_process, setup):
    out = one_process[0]
    with pytest.raises(InputError, match="already holds a study"):
        ST.run(_inputs(setup), str(setup[1]), out, quiet=True)
    with pytest.raises(InputError, match="differs in: config"):
        ST.run(_inputs(setup, seed=1), str(setup[1]), out, resume=True, quiet=True)
    with pytest.raises(InputError, match="below the study's 4"):
        ST.run(_inputs(setup, draws=2), str(setup[1]), out, resume=True, quiet=True)
    res = ST.run(_inputs(setup), str(setup[1]), out, resume=True, quiet=True)  # nothing left
    assert res.computed == 0 and res.resumed == 4


@contextlib.contextmanager
def _running(cmd: list[str]) -> Iterator[subprocess.Popen]:
    """A subprocess with piped output that is ended and reaped on the way out, whatever the
    test did (no process left running, no pipe left open)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def _lines(path: Path) -> int:
    """Whole lines written so far (a study appends each row whole)."""
    try:
        return path.read_text(encoding="utf-8").count("\n")
    except FileNotFoundError:
        return 0


def _wait_rows(path: Path, n: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t = time.monotonic()
    while _lines(path) < n:
        if proc.poll() is not None:
            raise AssertionError(f"the study ended early: {proc.communicate()}")
        if time.monotonic() - t > timeout:
            raise AssertionError("no rows in time")
        time.sleep(0.2)


# The CLI in a subprocess whose draws from `HOLD_FROM` on wait (in an interruptible sleep) until
# SIGINT arrives: the interrupt then always lands mid-study, however fast the machine.
HOLD_FROM = 2
HELD = f"""
import sys, time
from lifedet.experiments.study import runner
real = runner.run_draw
def held(inp, index):
    if index >= {HOLD_FROM}:
        time.sleep(600)
    return real(inp, index)
runner.run_draw = held
from lifedet.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_ctrl_c_leaves_a_valid_partial_study_that_resume_completes(one_process, setup, tmp_path):
    out = tmp_path / "interrupted"
    cmd = _cli(setup, out, "--draws", "4", "--jobs", "1")
    with _running([sys.executable, "-c", HELD, *cmd[3:]]) as proc:
        _wait_rows(out / ST.ROWS_JSONL, HOLD_FROM, proc)
        time.sleep(0.2)  # draw HOLD_FROM is waiting now
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    kept = (out / ST.ROWS_JSONL).read_text().splitlines()
    assert len(kept) == HOLD_FROM and "--resume completes the study" in err
    assert f"{HOLD_FROM} of 4 draws kept" in err
    assert all(json.loads(x) for x in kept)  # every line whole
    assert "PARTIAL" in (out / ST.SUMMARY_TXT).read_text()
    r = subprocess.run(_cli(setup, out, "--resume", "--jobs", "1"), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"({4 - len(kept)} draws computed, {len(kept)} resumed" in r.stderr
    assert "warning" not in r.stderr  # the kept rows pass their digests
    done = (out / ST.ROWS_JSONL).read_text().splitlines()
    assert done[:len(kept)] == kept  # the finished rows are untouched
    assert (out / ST.ROWS_JSONL).read_bytes() == (one_process[0] / ST.ROWS_JSONL).read_bytes()
    assert (out / ST.ROWS_CSV).read_bytes() == (one_process[0] / ST.ROWS_CSV).read_bytes()


def _pool_workers(pid: int) -> list[int]:
    """The spawned pool workers among a process's children (not the resource tracker)."""
    psutil = pytest.importorskip("psutil", reason="psutil (a dask dependency) finds the pool's workers")
    return [p.pid for p in psutil.Process(pid).children(recursive=True)
            if "spawn_main" in " ".join(p.cmdline())]


@contextlib.contextmanager
def _study_with_a_pool(setup, out, draws: int) -> Iterator[tuple[subprocess.Popen, list[int]]]:
    """`lifedet study` on a local pool of 2, once its first draw is written: (process, the
    pool's worker pids), at least one worker. Whatever happens, the study and its workers are
    ended on the way out."""
    workers: list[int] = []
    try:
        with _running(_cli(setup, out, "--draws", str(draws), "--jobs", "2")) as proc:
            _wait_rows(out / ST.ROWS_JSONL, 1, proc)
            workers = _pool_workers(proc.pid)
            assert workers
            yield proc, workers
    finally:
        _reap(workers, wait=5.0)


def _reap(pids: list[int], wait: float) -> list[int]:
    """Wait up to `wait` s for the processes `pids` to end, then SIGKILL those left: the pids
    that were left."""
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline and any(os.path.exists(f"/proc/{w}") for w in pids):
        time.sleep(0.2)
    left = [w for w in pids if os.path.exists(f"/proc/{w}")]
    for w in left:  # do not leave them to the rest of the suite
        with contextlib.suppress(ProcessLookupError):
            os.kill(w, signal.SIGKILL)
    return left


def test_a_local_worker_killed_mid_study_loses_nothing(one_process, setup, tmp_path):
    out = tmp_path / "killed-local"
    with _study_with_a_pool(setup, out, draws=3) as (proc, workers):
        os.kill(max(workers), signal.SIGKILL)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    three = (one_process[0] / ST.ROWS_JSONL).read_text().splitlines()[:3]
    assert (out / ST.ROWS_JSONL).read_text().splitlines() == three


def test_pool_workers_end_with_a_killed_parent(setup, tmp_path):
    """SIGKILL on the study itself (no chance to stop its pool): its workers exit on their own
    instead of finishing their draw and blocking on the dead pipe forever."""
    out = tmp_path / "parent-killed"
    with _study_with_a_pool(setup, out, draws=6) as (proc, workers):
        proc.kill()
        proc.communicate(timeout=60)
        left = _reap(workers, wait=20.0)
    assert not left, f"pool workers {left} outlived their killed parent"

# ---------------------------------------------------------------------------------------------
# a real Dask cluster on 127.0.0.1: `dask scheduler` and two `dask worker` processes


# the running environment's Dask (not whatever `dask` is first on PATH): its scheduler and
# worker command-line modules, run by this interpreter
DASK_SCHEDULER = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
DASK_WORKER = [sys.executable, "-m", "distributed.cli.dask_worker"]


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    if not BK.dask_available():
        pytest.skip("Dask is not installed (pip install 'lifedet[cluster]')")
    from distributed import Client

    d = tmp_path_factory.mktemp("dask")
    sched_file = d / "scheduler.json"
    env = dict(os.environ)
    procs: list[subprocess.Popen] = []

    def start(cmd: list[str]) -> None:
        procs.append(subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, env=env, start_new_session=True))

    try:
        start([*DASK_SCHEDULER, "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
               "--scheduler-file", str(sched_file)])
        t = time.monotonic()
        while not sched_file.exists():
            assert procs[0].poll() is None, "the scheduler exited"
            assert time.monotonic() - t < 60, "the scheduler did not start"
            time.sleep(0.2)
        for _ in range(2):
            start([*DASK_WORKER, "--scheduler-file", str(sched_file), "--nthreads", "1",
                   "--host", "127.0.0.1", "--no-dashboard", "--local-directory", str(d)])
        address = json.loads(sched_file.read_text())["address"]
        with Client(address, timeout=30) as c:
            c.wait_for_workers(2, timeout=90)
        yield address
    finally:
        # only the process groups this fixture started (each worker's nanny and its worker
        # process), even if their leader has exited already
        for p in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)


def test_dask_gives_the_same_bytes(one_process, setup, dask_cluster):
    out = setup[0] / "dask"
    ST.run(_inputs(setup), str(setup[1]), out, scheduler=dask_cluster, quiet=True)
    assert _files(out) == _files(one_process[0])


def test_a_dask_worker_killed_mid_study_loses_nothing(one_process, setup, dask_cluster, tmp_path):
    from distributed import Client

    out = tmp_path / "killed-dask"
    with _running(_cli(setup, out, "--draws", "5", "--scheduler", dask_cluster)) as proc:
        _wait_rows(out / ST.ROWS_JSONL, 1, proc)
        with Client(dask_cluster, timeout=30) as c:
            pids = c.run(os.getpid)
        os.kill(max(pids.values()), signal.SIGKILL)  # a worker process (its nanny restarts it)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    rows = _rows(out)
    assert [r.draw for r in rows] == list(range(5))
    four = (one_process[0] / ST.ROWS_JSONL).read_text().splitlines()
    assert (out / ST.ROWS_JSONL).read_text().splitlines()[:4] == four  # draw i ignores N


def test_experiment_jobs_run_on_dask_as_on_the_local_pool(dask_cluster, tmp_path):
    from lifedet import experiments as E

    cfg = E.tiny_config(lambdas=(0.72, 0.935), t_biotic=(0.95,), t_abiotic=(0.05,), rates=(0.03,),
                        episodes=100, steps=30, pairings=(E.Pairing("consistent", "default", "orbilander",
                                                                    conops_variants=("algorithm1",)),))
    a, b = tmp_path / "local", tmp_path / "dask"
    E.run("pareto", cfg, a, jobs=1, quiet=True)
    res = E.run("pareto", cfg, b, scheduler=dask_cluster, quiet=True)
    assert res.computed == 2 + 3
    for f in ("runs.csv", "results.json", "index.html", "pareto-consistent.svg", "throughput-consistent.svg"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f


# ---------------------------------------------------------------------------------------------
# input errors


def test_a_scheduler_without_dask_exits_2_saying_how_to_install(setup, monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(BK, "dask_available", lambda: False)
    _, pol, specs, *_ = setup
    assert main(["study", "robustness", str(pol), str(specs), "--draws", "2", "--out", str(tmp_path / "s"),
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "pip install 'lifedet[cluster]'" in capsys.readouterr().err
    assert main(["experiment", "pareto", "--out", str(tmp_path / "e"), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "--scheduler: a Dask scheduler needs the optional extra" in capsys.readouterr().err


def test_input_errors_exit_2(setup, tmp_path, capsys):
    _, pol, specs, mission, *_ = setup
    out = str(tmp_path / "x")
    assert main(["study", "robustness", str(pol), str(specs), "--out", out]) == 2
    assert "--draws: required" in capsys.readouterr().err
    bare = tmp_path / "bare.toml"
    bare.write_text(mission.text[:mission.text.index("\n[uncertainty]")] + "\n")
    assert main(["study", "robustness", str(pol), str(specs), "--draws", "2", "--out", out,
                 "--mission", str(bare)]) == 2
    assert "no [uncertainty] table" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(mission.text.replace("o5 = { spread = 0.1, temper = 0.1 }", "o5 = { spread = 0.1, temper = -1 }"))
    assert main(["study", "robustness", str(pol), str(specs), "--draws", "2", "--out", out,
                 "--mission", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "key 'uncertainty.nodes.o5.temper'" in err and f"{bad}:" in err
    assert main(["study", "robustness", str(pol), str(specs), "--draws", "2", "--jobs", "2",
                 "--scheduler", "x:1"]) == 2  # argparse: not both
    capsys.readouterr()


def test_the_report_shows_the_study(one_process, setup, tmp_path, capsys):
    """`lifedet report --study DIR`: the section's counts are the rows' own (counted here from
    rows.jsonl), its text from the folder is escaped, and another policy's study is flagged."""
    import shutil

    from markupsafe import escape

    from verify.run import report_policy

    out = tmp_path / "study"
    shutil.copytree(one_process[0], out)
    evil = '<script>alert(1)</script>"><img src=x onerror=alert(2)>'
    _rekey(out, lambda man: man["identity"]["uncertainty"].__setitem__("description", evil))
    policy = setup[5]
    study = ST.report_section(out, policy)
    assert study["same_policy"] and study["draws"] == 4
    one = tmp_path / "one.toml"  # the page around the section: one quick property
    one.write_text("[[property]]" + SPECS.split("[[property]]")[1])
    _, page = report_policy(open_policy(setup[1]), open_specs(one), selfcheck=False, study=study)
    section = page[page.index('<h2 id="study">'):page.index('<h2 id="tool">')]
    rows = [json.loads(x) for x in (out / ST.ROWS_JSONL).read_text().splitlines()]
    for pid in ("evidence-before-declaration-resets", "feasible-actions-reachable"):
        k = sum(p["status"] == "VIOLATED" for r in rows for p in r["properties"] if p["id"] == pid)
        assert f"<tr><td>{pid}</td>" in section and f"{k}/4 (" in section.split(f"<tr><td>{pid}</td>")[1].split("</tr>")[0]
    assert evil not in page and str(escape(evil)) in section
    assert section.count("<svg") == 2 and "different policy" not in section

    other = {**study, "same_policy": False}
    _, page = report_policy(open_policy(setup[1]), open_specs(one), selfcheck=False, study=other)
    assert "run on a different policy" in page
    with pytest.raises(InputError, match="no study here"):
        ST.report_section(tmp_path, policy)
    # the command: the section in the page it writes; a folder without a study exits 2
    page_file = tmp_path / "r.html"
    rc = main(["report", str(setup[1]), str(one), "--study", str(out), "--no-selfcheck", "-o", str(page_file)])
    assert rc == 0 and '<h2 id="study">' in page_file.read_text()
    assert main(["report", str(setup[1]), str(one), "--study", str(tmp_path / "none"), "--no-selfcheck",
                 "-o", str(tmp_path / "x.html")]) == 2
    assert "--study" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# integrity of the study folder


def _copy(one_process, tmp_path, name: str) -> Path:
    import shutil

    out = tmp_path / name
    shutil.copytree(one_process[0], out)
    return out


def _rekey(out: Path, edit) -> None:
    """Edit the manifest of the study in `out` and write its rows again for the edited identity:
    the folder of a study that really had that identity (its rows pass their digests)."""
    folder = ST.StudyFolder(out)
    man = folder.manifest()
    rows, nominal = folder.rows(man), folder.nominal(man)
    edit(man)
    (out / ST.MANIFEST).write_text(json.dumps(man))
    resolve = man["identity"]["config"]["resolve"]
    folder.rewrite(rows, man["identity"], resolve)
    folder.append(nominal, man["identity"], resolve)


def test_an_edited_row_never_enters_the_summary_and_resume_recomputes_it(one_process, setup, tmp_path, capsys):
    out = _copy(one_process, tmp_path, "edited")
    lines = (out / ST.ROWS_JSONL).read_text().splitlines()
    edited = json.loads(lines[1])  # draw 1: its feasible-actions verdict turned VIOLATED by hand
    assert edited["draw"] == 1
    prop = next(p for p in edited["properties"] if p["id"] == "feasible-actions-reachable")
    assert prop["status"] == "PROVED"
    prop["status"] = "VIOLATED"
    lines[1] = json.dumps(edited, sort_keys=True)  # the old digest kept
    old_format = json.loads(lines[2])  # draw 2 as rows were written before they had digests
    del old_format["digest"]
    lines[2] = json.dumps(old_format, sort_keys=True)
    (out / ST.ROWS_JSONL).write_text("\n".join(lines) + "\n")

    with pytest.warns(ST.StudyRowWarning, match=r"2 lines not used \(line 2: draw 1 fails its digest"
                                                r".*line 3: draw 2 has no digest"):
        s = ST.load_summary(out)
    assert s.draws_done == 2 and not s.complete
    feasible = next(p for p in s.properties if p.id == "feasible-actions-reachable")
    assert feasible.violated.k == 0 and feasible.violated.n == 2  # the edit is not believed
    with pytest.warns(ST.StudyRowWarning):
        section = ST.report_section(out, setup[5])
    assert section["draws"] == 2 and not section["complete"]

    # the same content re-serialised (another key order, other spacing) still passes
    row0 = json.loads(lines[0])
    assert [r.draw for r in ST.read_rows(_one_line(tmp_path, json.dumps(row0, indent=2).replace("\n", "")),
                                         ST.study_key(ST.identity(_inputs(setup))), 1 << 20)] == [0]
    # ... but not as a row of another study (another seed)
    with pytest.warns(ST.StudyRowWarning, match="fails its digest"):
        assert ST.read_rows(out / ST.ROWS_JSONL, ST.study_key(ST.identity(_inputs(setup, seed=1))), 1 << 20) == []

    assert main(_cli(setup, out, "--resume", "--jobs", "1")[3:]) == 0
    err = capsys.readouterr().err
    assert "lifedet: warning:" in err and "fails its digest" in err and "has no digest" in err
    assert "(2 draws computed, 2 resumed" in err
    assert (out / ST.ROWS_JSONL).read_bytes() == (one_process[0] / ST.ROWS_JSONL).read_bytes()
    assert (out / ST.SUMMARY_JSON).read_bytes() == (one_process[0] / ST.SUMMARY_JSON).read_bytes()


def _one_line(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "one-row.jsonl"
    p.write_text(text + "\n")
    return p


@pytest.mark.parametrize("edit, field", [
    (lambda m: m.__setitem__("draws", "two"), "draws"),
    (lambda m: m.pop("draws"), "draws"),
    (lambda m: m.__setitem__("draws", 10**9), "draws"),
    (lambda m: m.__setitem__("identity", [m["identity"]]), "identity"),
    (lambda m: m["identity"].__setitem__("properties", "all"), "identity.properties"),
    (lambda m: m["identity"]["config"].__setitem__("resolve", "no"), "identity.config.resolve"),
])
def test_a_malformed_manifest_exits_2_naming_file_and_field(one_process, setup, tmp_path, capsys, edit, field):
    out = _copy(one_process, tmp_path, "bad-manifest")
    man = json.loads((out / ST.MANIFEST).read_text())
    edit(man)
    (out / ST.MANIFEST).write_text(json.dumps(man))
    assert main(_cli(setup, out, "--resume")[3:]) == 2  # --draws from the manifest
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{out / ST.MANIFEST}: field '{field}': expected" in err, err
    assert main(["report", str(setup[1]), str(setup[2]), "--study", str(out), "--no-selfcheck",
                 "-o", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"field '{field}'" in err and not (tmp_path / "r.html").exists()


@pytest.mark.parametrize("name, make", [
    (ST.ROWS_JSONL, lambda p: os.mkfifo(p)),
    (ST.NOMINAL_JSON, lambda p: os.mkfifo(p)),
    (ST.MANIFEST, lambda p: os.symlink("/dev/zero", p)),
    (ST.ROWS_JSONL, lambda p: os.mkdir(p)),
])
def test_a_study_file_that_is_not_a_regular_file_exits_2_without_waiting(one_process, setup, tmp_path, name, make):
    out = _copy(one_process, tmp_path, "special")
    (out / name).unlink()
    make(out / name)
    r = subprocess.run(_cli(setup, out, "--resume", "--draws", "4"), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert str(out / name) in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_a_folder_that_cannot_be_written_exits_2(one_process, setup, tmp_path, capsys, monkeypatch):
    out = _copy(one_process, tmp_path, "read-only")
    if os.geteuid() != 0:  # a real read-only folder (root writes anyway: then a failing write)
        os.chmod(out, 0o555)
    else:
        from lifedet.experiments.study import folder as F

        def refuse(path, text):
            raise PermissionError(13, "Permission denied", str(path))
        monkeypatch.setattr(F, "write_text", refuse)
    try:
        assert main(_cli(setup, out, "--resume")[3:]) == 2
    finally:
        os.chmod(out, 0o755)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{out}: cannot write" in err and "Permission denied" in err


def test_draws_above_the_bound_and_outputs_onto_inputs_exit_2_creating_nothing(setup, tmp_path, capsys):
    import shutil

    _, pol, specs, *_ = setup
    out = tmp_path / "never"
    assert main(["study", "robustness", str(pol), str(specs), "--draws", str(ST.MAX_DRAWS + 1),
                 "--out", str(out)]) == 2
    assert f"--draws: expected an integer in [1, {ST.MAX_DRAWS}]" in capsys.readouterr().err
    assert not out.exists()
    before = pol.read_bytes()
    assert main(["study", "robustness", str(pol), str(specs), "--draws", "2", "--out", str(pol)]) == 2
    assert "--out" in capsys.readouterr().err and pol.read_bytes() == before
    inside = tmp_path / "inside"
    inside.mkdir()
    shutil.copy(specs, inside / ST.ROWS_CSV)  # the spec file where the study would write rows.csv
    assert main(["study", "robustness", str(pol), str(inside / ST.ROWS_CSV), "--draws", "2",
                 "--out", str(inside)]) == 2
    err = capsys.readouterr().err
    assert f"--out (rows.csv) {inside / ST.ROWS_CSV} is the same file as SPECS" in err
    assert (inside / ST.ROWS_CSV).read_text() == specs.read_text() and sorted(os.listdir(inside)) == [ST.ROWS_CSV]


def test_an_unreachable_scheduler_leaves_no_folder(setup, tmp_path, capsys, monkeypatch):
    if not BK.dask_available():
        pytest.skip("Dask is not installed (pip install 'lifedet[cluster]')")
    monkeypatch.setattr(BK, "CONNECT_TIMEOUT_S", 1)
    _, pol, specs, *_ = setup
    out = tmp_path / "never"
    assert main(["study", "robustness", str(pol), str(specs), "--draws", "2", "--out", str(out),
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err and not out.exists()


# ---------------------------------------------------------------------------------------------
# unbounded values: a policy that never declares


LIVELOCK_SPECS = """
[[property]]
id = "mean-steps"
kind = "mean_steps_to_declaration"
scope = "resets"
severity = "major"
max_steps = 50

[[property]]
id = "declares-eventually"
kind = "declares_eventually"
scope = "reachable"
severity = "critical"
"""


def _strict(text: str):
    """JSON as a strict reader sees it: NaN / Infinity tokens are refused."""
    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=refuse)


@pytest.mark.filterwarnings("ignore:invalid value encountered in subtract:RuntimeWarning")  # verify: inf - inf
def test_a_policy_that_never_declares_goes_through_every_output(setup, hand_policy, tmp_path):
    from verify.run import report_policy

    _, _, _, mission, model, _ = setup
    livelock = hand_policy(model, mission, {x: [([0.0, 0.0], "accumulate")] for x in range(model.n_volumes)})
    pol = tmp_path / "livelock.npz"
    livelock.save(pol)
    specs = tmp_path / "livelock.toml"
    specs.write_text(LIVELOCK_SPECS)
    out = tmp_path / "study"
    inp = ST.inputs(livelock, mission, model.likelihoods, draw_verifier(specs),
                    ST.StudyConfig(draws=2, episodes=50, steps=20))
    res = ST.run(inp, str(pol), out, quiet=True)
    mean = next(p for p in res.summary.properties if p.id == "mean-steps")
    assert mean.nominal == "VIOLATED" and mean.violated.k == 2
    assert mean.upper.maximum == float("inf") and mean.upper.median == float("inf")

    rows = [_strict(x) for x in (out / ST.ROWS_JSONL).read_text().splitlines()]
    for r in rows + [_strict((out / ST.NOMINAL_JSON).read_text())]:
        m = next(p for p in r["properties"] if p["id"] == "mean-steps")
        assert m["upper"] == "inf" and m["lower"] >= 1999 and m["status"] == "VIOLATED"
        assert r["fixed"]["declarations"] == 0 and r["fixed"]["fnr"]["value"] is None
    assert [r.properties[0].upper for r in _rows(out)] == [float("inf")] * 2  # read back
    csv_rows = (out / ST.ROWS_CSV).read_text().splitlines()
    assert len(csv_rows) == 3 and all(",VIOLATED,VIOLATED," in x for x in csv_rows[1:])
    summary = _strict((out / ST.SUMMARY_JSON).read_text())
    upper = next(p for p in summary["properties"] if p["id"] == "mean-steps")["upper"]
    assert upper["maximum"] == upper["median"] == upper["nominal"] == "inf"
    assert "mean-steps" in (out / ST.SUMMARY_TXT).read_text()

    section = ST.report_section(out, livelock)
    row = next(p for p in section["properties"] if p["id"] == "mean-steps")
    assert row["upper_note"] == "inf in every draw"
    one = tmp_path / "one.toml"
    one.write_text("[[property]]" + LIVELOCK_SPECS.split("[[property]]")[2])
    _, page = report_policy(open_policy(pol), open_specs(one), selfcheck=False, study=section)
    assert "inf in every draw" in page[page.index('<h2 id="study">'):]


def test_unbounded_values_are_summarised_as_values_not_as_undefined(one_process):
    """A proved upper bound of inf is a value: quantiles reach it (numpy's interpolation gives
    NaN between two infinities), the summary text shows it; finite data keeps numpy's numbers."""
    import numpy as np

    from lifedet.experiments.study.summary import quantiles

    finite = np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0])
    assert quantiles(finite) == [float(x) for x in np.quantile(finite, [0.05, 0.25, 0.5, 0.75, 0.95])]
    assert quantiles(np.array([1.0, 2.0, np.inf, np.inf])) == pytest.approx([1.15, 1.75, *[float("inf")] * 3])
    assert quantiles(np.array([np.inf])) == [float("inf")] * 5
    d = ST.Distribution.of([10.0, float("inf"), float("nan")], float("inf"))
    assert (d.n, d.undefined, d.minimum, d.maximum, d.nominal, d.mean) == (2, 1, 10.0, float("inf"), float("inf"), float("inf"))

    rows = ST.StudyFolder(one_process[0]).rows(ST.StudyFolder(one_process[0]).manifest())
    man = ST.StudyFolder(one_process[0]).manifest()
    from dataclasses import replace

    bounded = [replace(r, properties=tuple(replace(p, upper=float("inf")) if (r.draw, p.id) == (3, "misclassification-5pct")
                                           else p for p in r.properties)) for r in rows]
    s = ST.summarise(bounded, None, man)
    assert "worst inf" in ST.format_summary(s)
    from lifedet import jsonsafe

    assert _strict(jsonsafe.dumps(s.to_dict()))

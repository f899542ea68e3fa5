"""The experiment pipeline (lifedet/experiments/) end to end on a tiny configuration: CSV,
figures and index.html, the cache on a second run (and a cache file written by hand in the
stored format), reproducible output, escaped HTML; Ctrl-C on the local pool (the backends of
the studies) stops the workers and keeps the finished jobs."""
from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from importlib import resources

import pytest
from hypothesis import given
from hypothesis import strategies as st

from lifedet import experiments as E
from lifedet.cli import main
from lifedet.metrics import Metrics

EVIL = '<script>alert("x")</script>'


@pytest.fixture(scope="module")
def tiny():
    pairings = (E.Pairing("consistent", "default model " + EVIL, "orbilander",
                          conops_variants=("algorithm1",)),
                E.Pairing("authors", "authors' pairing", "orbilander-authors",
                          truth="orbilander-authors-testnet", conops_variants=("authors",)))
    return E.tiny_config(lambdas=(0.72, 0.935), t_biotic=(0.95, 1.0), t_abiotic=(0.0, 0.05),
                         rates=(0.03, 0.1), episodes=150, steps=40, pairings=pairings)


@pytest.fixture(scope="module")
def first_run(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("exp")
    res = E.run("all", tiny, out, jobs=2, quiet=True)
    files = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    return out, res, files


def test_outputs_exist_and_count_every_run(first_run, tiny):
    out, res, files = first_run
    for name in ("runs.csv", "results.json", "index.html", "pareto-consistent.svg",
                 "pareto-authors.svg", "action-maps-consistent.svg", "alpha-vectors-consistent.svg"):
        assert name in files, name
    rows = list(csv.DictReader(files["runs.csv"].decode().splitlines()))
    # per pairing: 2 λ + 4 ConOps (pareto); 2 rates × (2 λ × 2 modes + 1 ConOps) (off-nominal)
    assert len(rows) == 2 * (2 + 4 + 2 * (2 * 2 + 1))
    assert {r["section"] for r in rows} == {"pareto", "offnominal"}
    assert all(r["seed"] == "0" and r["episodes"] == "150" and r["steps"] == "40" for r in rows)
    fixed = [r for r in rows if r["policy_mode"] == "nominal fixed" and r["env_rate"] == "0.1"]
    assert fixed and all(r["solve_rate"] == "0.03" for r in fixed)
    # 2 planning missions × (2 λ nominal + 2 λ at 0.1) policies, 8 + 22 distinct runs
    assert res.computed == 2 * 4 + len({r["run"] for r in rows})
    data = json.loads(files["results.json"])
    assert set(data) == {"which", "config", "summary", "runs"} and data["which"] == "all"
    assert set(data["summary"]["pairings"]) == {"consistent", "authors"}
    assert data["runs"] == [r.to_dict() for r in res.rows]
    assert len(data["runs"]) == len(rows) and all("lambda" in r and "metrics" in r for r in data["runs"])
    assert files["pareto-consistent.svg"].startswith(b"<?xml")


def test_results_are_frozen_and_the_cache_format_is_stable(first_run):
    out, res, _ = first_run
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.rows[0].section = "x"
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.summary.pairing("authors").label = "x"
    for r in res.rows:
        d = r.metrics.to_dict()
        assert Metrics.from_dict(d).to_dict() == d
        # DIR/.cache/runs/<key>.json = {"key": ..., "metrics": Metrics.to_dict()}
        stored = (out / ".cache" / "runs" / f"{r.run}.json").read_text(encoding="utf-8")
        assert stored == json.dumps({"key": r.run, "metrics": d}, sort_keys=True)
    assert len(list((out / ".cache" / "policies").glob("*.npz"))) == 2 * 4


def test_paper_numbers_printed_beside_ours(first_run):
    _, res, files = first_run
    text = E.format_summary(res)
    assert "31.7 %" in text and "72.4 %" in text and "17.0 %" in text
    off = res.summary.pairing("authors").offnominal
    assert any(e.method.startswith("ConOps authors' code") for e in off)
    data = json.loads(files["results.json"])
    assert [e["method"] for e in data["summary"]["pairings"]["authors"]["offnominal"]] == \
        [e.method for e in off]
    assert data["summary"] == json.loads(json.dumps(res.summary.to_dict()))


def test_second_run_hits_the_cache_and_reproduces(first_run, tiny):
    out, res, files = first_run
    again = E.run("all", tiny, out, jobs=2, quiet=True)
    assert again.computed == 0 and again.cached == res.computed
    for name, data in files.items():
        assert (out / name).read_bytes() == data, name  # CSV, JSON, SVG and HTML byte-identical


def test_a_changed_setting_recomputes_only_what_changed(first_run, tiny):
    out, res, _ = first_run
    more = replace(tiny, t_abiotic=(0.0, 0.05, 0.02))
    r = E.run("pareto", more, out, jobs=1, quiet=True)
    assert r.computed == 2 * 2  # the new T_abiotic column of each pairing's ConOps grid


def test_an_unreadable_cached_run_is_recomputed_identically(first_run, tiny):
    out, res, files = first_run
    runs = sorted({r.run for r in res.rows})
    (out / ".cache" / "runs" / f"{runs[0]}.json").write_text("{", encoding="utf-8")
    other = out / ".cache" / "runs" / f"{runs[1]}.json"
    other.write_text(json.dumps({"key": "another", "metrics": {}}), encoding="utf-8")
    again = E.run("all", tiny, out, jobs=1, quiet=True)
    assert again.computed == 2
    for name, data in files.items():
        assert (out / name).read_bytes() == data, name


def test_html_escapes_every_value(first_run):
    _, _, files = first_run
    html = files["index.html"].decode()
    assert EVIL not in html and "<script" not in html
    assert "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt;" in html
    assert 'src="pareto-consistent.svg"' in html and "Off-nominal" in html


def test_figures_colour_each_action_as_the_report_does(first_run, default_model):
    """The action maps and alpha vectors the pipeline writes draw every action in its role
    colour, the report's (`lifedet.figures.colours`): read back from each legend by name."""
    import re
    import xml.etree.ElementTree as ET

    from lifedet.figures import model_colours

    report = dict(zip(default_model.action_names, model_colours(default_model)))
    for name in ("action-maps-consistent.svg", "alpha-vectors-consistent.svg", "action-maps-authors.svg"):
        legend = next(g for g in ET.fromstring(first_run[2][name]).iter("{http://www.w3.org/2000/svg}g")
                      if re.search(r"legend_\d+$", g.get("id", "")))
        shown, key = {}, None
        for child in legend:  # a key (patch or line), then its label
            label = "".join(child.itertext()).strip()
            colours = re.findall(r"(?:fill|stroke): (#[0-9a-f]{6})", " ".join(e.get("style", "") for e in child.iter()))
            if label and key:
                shown[label.split(" ", 1)[1]] = key
            key = None if label else (colours[-1] if colours else None)
        actions = {k: v for k, v in shown.items() if k in report}
        assert len(actions) >= 2, (name, shown)
        assert actions == {k: report[k] for k in actions}, name

def test_offnominal_alone_and_bad_input(tmp_path, tiny, capsys):
    r = E.run("offnominal", replace(tiny, pairings=tiny.pairings[:1]), tmp_path, quiet=True)
    assert all(row.section == "offnominal" for row in r.rows)
    assert not list(tmp_path.glob("*.svg"))
    assert r.summary.pairing("consistent").pareto is None
    assert "highlight" not in json.loads((tmp_path / "results.json").read_text())["summary"]["pairings"]["consistent"]
    with pytest.raises(E.InputError):
        E.run("sweep", tiny, tmp_path)
    with pytest.raises(E.InputError, match="unique"):
        E.run("all", replace(tiny, pairings=tiny.pairings[:1] * 2), tmp_path)
    (tmp_path / "file").write_text("x")
    with pytest.raises(E.InputError, match="not a folder") as err:
        E.run("all", tiny, tmp_path / "file")
    assert "--" not in str(err.value)  # library errors name no CLI flag
    for argv, flag in ((["experiment", "all", "--episodes", "0"], "--episodes"),
                       (["experiment", "all", "--jobs", "0"], "--jobs"),
                       (["experiment", "all", "--precision", "-1"], "--precision")):
        assert main(argv) == 2
        assert flag in capsys.readouterr().err
    try:  # argparse rejects the choice itself (E.WHICH); main returns or raises its exit code
        code = main(["experiment", "nope"])
    except SystemExit as e:
        code = e.code
    assert code == 2 and "invalid choice" in capsys.readouterr().err


def test_registry_template_and_light_import():
    assert E.WHICH == ("pareto", "offnominal", "all")
    assert (resources.files("lifedet.experiments") / "templates" / "index.html.j2").is_file()
    # the CLI reads E.WHICH while building its parser: importing the package stays light
    code = "import sys, lifedet.experiments as E; E.WHICH; print('scipy' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"


def test_default_grids_are_the_papers():
    cfg = E.Config()
    assert len(cfg.lambdas) == 61 and cfg.lambdas[0] == 0.7 and cfg.lambdas[-1] == 1.0
    assert 0.72 in cfg.lambdas and 0.935 in cfg.lambdas
    assert cfg.t_biotic == tuple(round(0.9 + 0.01 * i, 2) for i in range(11))
    assert cfg.t_abiotic == tuple(round(0.01 * i, 2) for i in range(11))
    assert (cfg.episodes, cfg.steps) == (10_000, 200) and cfg.rates == (0.03, 0.1)
    assert cfg.conops_thresholds == (0.999, 0.001) and cfg.precision == 1e-6


@given(st.lists(st.tuples(st.integers(0, 6), st.integers(0, 6)), min_size=1, max_size=25),
       st.booleans())
def test_non_dominated_is_the_skyline(points, maximise):
    """The throughput front against a second formulation: a point is on it iff its `other` is
    strictly better than every point of strictly lower error, and best among equal errors."""
    from lifedet.experiments.summary import non_dominated

    err = [float(e) for e, _ in points]
    oth = [float(o) for _, o in points]
    cost = [-o if maximise else o for o in oth]  # lower is better
    expected = []
    for e, c in zip(err, cost):
        lower = [cj for ej, cj in zip(err, cost) if ej < e]
        same = [cj for ej, cj in zip(err, cost) if ej == e]
        expected.append((not lower or c < min(lower)) and c == min(same))
    assert non_dominated(err, oth, maximise) == expected


def test_non_dominated_leaves_undefined_points_off_the_front():
    from lifedet.experiments.summary import non_dominated

    nan = float("nan")
    assert non_dominated([0.1, nan, 0.2], [5.0, 9.0, nan], True) == [True, False, False]


def test_ctrl_c_stops_the_workers_and_keeps_the_finished_jobs(tmp_path):
    """`lifedet experiment` runs its jobs on the studies' local pool: on SIGINT it stops the
    spawned workers at once (they ignore SIGINT; the parent ends them), exits 130 saying where
    the finished jobs are, and every policy it cached is whole."""
    psutil = pytest.importorskip("psutil", reason="psutil (a dask dependency) finds the pool's workers")
    from lifedet.policy import AlphaVectorPolicy

    out = tmp_path / "exp"
    policies = out / ".cache" / "policies"
    cmd = [sys.executable, "-m", "lifedet", "experiment", "pareto", "--out", str(out), "--jobs", "2",
           "--episodes", "50", "--steps", "20", "--precision", "1e-3", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers: list[int] = []
    try:
        t = time.monotonic()
        while not list(policies.glob("*.npz")):  # 2 × 61 λ to solve: the sweep is far from done
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t < 120, "no policy solved in time"
            time.sleep(0.1)
        workers = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)
                   if "spawn_main" in " ".join(p.cmdline())]
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(psutil.pid_exists(w) for w in workers):
        time.sleep(0.1)
    left = [w for w in workers if psutil.pid_exists(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert f"interrupted: the finished solves and rollouts are kept in {out / '.cache'}" in err
    assert workers and not left, f"workers {left} outlived the interrupted experiment"
    done = list(policies.glob("*.npz"))
    assert done and len(done) < 2 * 61 and not list(policies.glob(".*"))  # no temporary left
    for p in done:
        AlphaVectorPolicy.load(p)


def test_pareto_inside_the_rules_draws_a_second_front(tmp_path):
    """`experiment pareto --rules-from`: the sweep is solved a second time inside the rules;
    those policies obey them at every belief of a fine grid (read from their regions), their
    rows and front appear beside the unconstrained sweep's, and the plain rows are the same
    runs as without rules."""
    import numpy as np

    from lifedet.policy import AlphaVectorPolicy
    from verify.specs import mission_rules, open_specs

    m = E.tiny_config().pairings[0]
    from lifedet import mission as M

    mission = M.load()
    table = mission_rules(open_specs("specs"), mission).table
    pair = (E.Pairing("consistent", "default", m.planning, conops_variants=("algorithm1",)),)
    cfg = E.tiny_config(lambdas=(0.935,), highlight=(0.935,), alpha_lambda=0.935, rates=(0.03,),
                        episodes=100, steps=30, pairings=pair, rules=dict(table), rules_precision=5e-2)
    res = E.run("pareto", cfg, tmp_path, jobs=1, quiet=True)
    ruled = [r for r in res.rows if r.method == "sarsop-rules"]
    plain = [r for r in res.rows if r.method == "sarsop"]
    assert len(ruled) == len(plain) == 1 and ruled[0].model_fingerprint != plain[0].model_fingerprint
    policies = [AlphaVectorPolicy.load(p) for p in (tmp_path / ".cache" / "policies").glob("*.npz")]
    inside = [p for p in policies if "[rules]" in p.mission_toml]
    assert len(inside) == 1 and len(policies) == 2
    pol = inside[0]
    b = np.linspace(0.0, 1.0, 2001)
    xx, bb = np.meshgrid(np.arange(pol.n_volumes), b, indexing="ij")
    acts = np.asarray(pol.action_names)[pol.regions.actions(xx.ravel(), bb.ravel())]
    assert not ((acts == "declare-biotic") & (bb.ravel() < 0.95)).any()
    assert not ((acts == "declare-abiotic") & (bb.ravel() > 0.05)).any()
    assert not np.isin(acts[np.isclose(bb.ravel(), 0.1)], ["declare-biotic", "declare-abiotic"]).any()
    data = json.loads((tmp_path / "results.json").read_text())
    assert "0.935" in data["summary"]["pairings"]["consistent"]["highlight_rules"]
    assert "inside the flight rules" in (tmp_path / "pareto-consistent.svg").read_text()
    assert "inside the flight rules" in (tmp_path / "index.html").read_text()
    assert "SARSOP inside the rules" in E.format_summary(res)

"""The batch benchmark: one JSON object per run, resume, the summary table, the CLI."""

import json

import pytest

from hapticrrt_jax import bench
from hapticrrt_jax.cli import main

FIELDS = ("task", "method", "seed", "goal_reached", "run_s", "compile_s", "haptic_distance", "mass",
          "final_error")


def test_records_resume_and_summary(tmp_path):
    out = tmp_path / "runs.jsonl"
    recs = bench.run(["pendulum"], ["hapticrrt"], 2, json_path=str(out), budget=1000)
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(recs) == len(lines) == 2
    for rec in lines:
        for f in FIELDS:
            assert f in rec
        assert rec["goal_reached"] is True and rec["planned_goal"] is True
        assert rec["haptic_distance"] > 0 and rec["run_s"] > 0 and rec["nodes"] <= 1000
    assert [r["seed"] for r in lines] == [0, 1]
    with pytest.raises(FileExistsError, match="resume"):
        bench.run(["pendulum"], ["hapticrrt"], 2, json_path=str(out), budget=1000)
    # resume: the two done runs are skipped, one new seed is appended
    calls = []
    recs = bench.run(["pendulum"], ["hapticrrt"], [0, 1, 2], json_path=str(out), resume=True, budget=1000,
                     progress=lambda i, n: calls.append((i, n)))
    assert calls == [(1, 1)]
    assert len(out.read_text().splitlines()) == 3 and len(recs) == 3
    rows = bench.summarize(recs)
    assert len(rows) == 1 and rows[0]["success"] == "3/3" and "Table I" in rows[0]["paper"]
    text = bench.format_table(rows)
    assert "hapticrrt" in text and "3/3" in text


def test_every_dmp_bbo_method_is_shown_beside_the_papers_dmp_bbo():
    recs = [{"task": "clip", "method": m, "seed": 0, "goal_reached": False}
            for m in ("dmp-bbo", "dmp-bbo-batched", "dmp-bbo-demo", "hapticrrt", "hapticrrt-shortcut", "atlas-rrt")]
    paper = {r["method"]: r["paper"] for r in bench.summarize(recs)}
    assert paper["dmp-bbo"] == paper["dmp-bbo-batched"] == paper["dmp-bbo-demo"] == bench.PAPER[("clip", "dmp-bbo")]
    assert paper["hapticrrt"] == paper["hapticrrt-shortcut"] == bench.PAPER[("clip", "hapticrrt")]
    assert paper["atlas-rrt"] == ""


def test_shortcut_method_reports_the_shortened_executed_path_and_adds_its_time():
    a, b = bench.run(["pendulum"], ["hapticrrt", "hapticrrt-shortcut"], [0], budget=1000,
                     progress=lambda i, n: None)
    assert a["method"] == "hapticrrt" and b["method"] == "hapticrrt-shortcut"
    assert a["goal_reached"] and b["goal_reached"] and b["nodes"] == a["nodes"]
    assert b["planned_haptic_distance"] == pytest.approx(a["haptic_distance"], rel=1e-5)   # midpoints added
    assert b["haptic_distance"] <= a["haptic_distance"] and b["shortcut_tries"] == 64
    assert b["run_s"] > b["shortcut_s"] > 0


def test_opt_method_reports_the_refined_executed_path_and_its_anytime_curve():
    import numpy as np

    import hapticrrt_jax as h

    a, b = bench.run(["pendulum"], ["hapticrrt", "hapticrrt-opt"], [0], budget=1000, progress=lambda i, n: None)
    assert b["method"] == "hapticrrt-opt" and a["goal_reached"] and b["goal_reached"] and b["nodes"] == a["nodes"]
    assert b["haptic_distance"] < b["planned_haptic_distance"] and b["refine_rounds"] >= b["refine_kept"] >= 1
    assert b["run_s"] > b["refine_s"] > 0 and b["refine_steps"] >= 10
    # the record's distance is the refined path's, executed: the same refinement run again
    task = h.load_task("pendulum")
    rf = h.refine(task, h.plan(task, key=__import__("jax").random.key(0), max_nodes=1000))
    assert b["haptic_distance"] == pytest.approx(rf.haptic_distance, rel=1e-9)
    (c,) = bench.anytime(["pendulum"], ["hapticrrt-opt"], [0], budget=1000)
    assert len(c["t"]) == len(c["hd"]) == rf.rounds + 1 and np.all(np.diff(c["t"]) >= 0) and c["t"][0] > 0
    assert np.all(np.diff(c["hd"]) <= 0) and c["hd"][-1] == pytest.approx(rf.haptic_distance, rel=1e-9)


def test_torn_last_line_is_skipped(tmp_path):
    f = tmp_path / "x.jsonl"
    f.write_text(json.dumps({"task": "t", "method": "m", "seed": 0}) + "\n{\"task\": \"t\", \"meth")
    assert len(bench.read_jsonl(str(f))) == 1


def test_bad_requests_are_errors():
    with pytest.raises(ValueError, match="unknown methods"):
        bench.run(["pendulum"], ["nope"], 1)
    with pytest.raises(ValueError, match="mass parameter"):
        bench.run([_massless()], ["hapticrrt"], 1, masses=[0.1])


def _massless(tmp=[]):  # noqa: B006 - a task file without a parameter m, written once
    import tempfile
    import textwrap

    if not tmp:
        f = tempfile.NamedTemporaryFile("w", suffix=".py", delete=False)
        f.write(textwrap.dedent("""
            import jax.numpy as jnp
            from hapticrrt_jax import Task
            task = Task(lambda z, u: 0.5 * (z[0] - u[0]) ** 2, z0=[0.0], u0=[0.0], u_low=[-1.0], u_high=[1.0])
        """))
        f.close()
        tmp.append(f.name)
    return tmp[0]


def test_cli_bench_prints_the_table_and_plots(tmp_path, capsys):
    out, png = tmp_path / "b.jsonl", tmp_path / "b.png"
    rc = main(["bench", "--tasks", "pendulum", "--methods", "hapticrrt", "--seeds", "1", "--budget", "1000",
               "--json", str(out), "--plot", str(png), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "success" in text and "1/1" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(out.read_text().splitlines()[0])["method"] == "hapticrrt"


def test_anytime_curves_and_plot(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np

    from hapticrrt_jax.plot import plot_anytime

    curves = bench.anytime(["pendulum"], ["hapticrrt", "dmp-bbo"], [0], budget=600)
    (rrt,) = [c for c in curves if c["method"] == "hapticrrt"]
    (dmp,) = [c for c in curves if c["method"] == "dmp-bbo"]
    for c in (rrt, dmp):
        assert len(c["t"]) == len(c["hd"]) >= 2 and np.all(np.diff(c["t"]) > 0) and c["t"][0] > 0
        assert c["hd"][-1] is not None  # both answer the pendulum
    # HapticRRT's answer only improves as the tree grows (no rewiring), and ends at the full tree's best
    hd = [h for h in rrt["hd"] if h is not None]
    assert np.all(np.diff(hd) <= 0)
    assert rrt["nodes"][-1] == 600
    import jax

    import hapticrrt_jax as h

    full = h.plan(h.load_task("pendulum"), key=jax.random.key(0), max_nodes=600, stop_at_goal=False)
    assert hd[-1] == pytest.approx(full.cost[full.goal].min())
    fig = plot_anytime(curves)
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 2 and ax.get_xscale() == "log"
    assert sorted(t.get_text() for t in ax.get_legend().get_texts()) == ["dmp-bbo", "hapticrrt"]
    with pytest.raises(ValueError, match="no anytime curve"):
        bench.anytime(["pendulum"], ["atlas-rrt"], [0])


def test_batched_dmp_bbo_is_one_program_per_task_with_one_record_per_seed(tmp_path):
    out = tmp_path / "b.jsonl"
    calls = []
    recs = bench.run(["pendulum"], ["dmp-bbo-batched"], [0, 1], json_path=str(out),
                     progress=lambda i, n: calls.append((i, n)))
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(recs) == len(lines) == 2 and [r["seed"] for r in lines] == [0, 1]
    assert calls == [(1, 2), (2, 2)]
    for rec in lines:
        for f in FIELDS:
            assert f in rec
        assert rec["batch"] == 2 and rec["run_s"] == pytest.approx(rec["batch_run_s"] / 2)
        assert rec["goal_reached"] is True and rec["rollouts"] > 0
    assert lines[0]["compile_s"] == lines[1]["compile_s"] > 0
    # resuming with two more seeds runs only those, as one batch (the same compiled program)
    recs = bench.run(["pendulum"], ["dmp-bbo-batched"], [0, 1, 2, 3], json_path=str(out), resume=True)
    new = [json.loads(x) for x in out.read_text().splitlines()[2:]]
    assert len(recs) == 4 and [r["seed"] for r in new] == [2, 3]
    assert all(r["batch"] == 2 and r["compile_s"] == 0.0 for r in new)
    row = bench.summarize(recs)[0]
    assert row["method"] == "dmp-bbo-batched" and row["success"] == "4/4"


@pytest.mark.slow
def test_dmp_bbo_demo_takes_a_demonstration_file_per_task(tmp_path, capsys):
    import numpy as np

    from hapticrrt_jax import load_task

    t = load_task("pendulum")
    u0, hi = np.asarray(t.u0), np.asarray(t.u_high)
    demo = np.linspace(u0, u0 + 0.5 * (hi - u0), 9)
    path = tmp_path / "demo.csv"
    np.savetxt(path, demo, delimiter=",", header="u_x, u_y (m)")
    np.testing.assert_array_equal(bench.load_demo(str(path)), demo)
    np.save(tmp_path / "demo.npy", demo)
    np.testing.assert_array_equal(bench.load_demo(str(tmp_path / "demo.npy")), demo)
    with pytest.raises(ValueError, match="need a demonstration for every task"):
        bench.run(["pendulum"], ["dmp-bbo-demo"], 1)
    with pytest.raises(ValueError, match="not benchmarked"):
        bench.run(["pendulum"], ["hapticrrt"], 1, demos={"clip": str(path)})
    assert main(["bench", "--tasks", "pendulum", "--methods", "dmp-bbo-demo", "--dmp-demo", "pendulum",
                 "--seeds", "1", "--no-progress"]) == 1
    assert "TASK[:VARIANT]=FILE" in capsys.readouterr().err
    out = tmp_path / "b.jsonl"
    assert main(["bench", "--tasks", "pendulum", "--methods", "dmp-bbo-demo", "--dmp-demo",
                 f"pendulum={path}", "--seeds", "1", "--json", str(out), "--no-progress"]) == 0
    rec = json.loads(out.read_text().splitlines()[0])
    assert rec["method"] == "dmp-bbo-demo" and rec["demo"] == str(path) and "error" not in rec
    assert rec["goal_reached"] is True and rec["compile_s"] > 0
    # `hapticrrt optimize --demo` runs the same optimisation (the same program, the same answer)
    capsys.readouterr()
    assert main(["optimize", "pendulum", "--demo", str(path), "--json"]) == 0
    opt = json.loads(capsys.readouterr().out)
    assert opt["demo"] == str(path) and opt["compile_s"] == 0.0
    assert opt["haptic_distance"] == pytest.approx(rec["haptic_distance"], rel=1e-6)
    # the batched method: one lane per seed, each optimize()'s loop from the same fitted DMP
    (b,) = bench.run(["pendulum"], ["dmp-bbo-demo-batched"], [0], demos={"pendulum": demo})
    assert b["demo"] == "array" and b["batch"] == 1 and "error" not in b
    assert b["haptic_distance"] == pytest.approx(rec["haptic_distance"], rel=1e-6)


def test_dmp_sigma_reaches_every_dmp_bbo_run_and_is_recorded(tmp_path, monkeypatch, capsys):
    """``dmp_sigma`` (``--dmp-sigma``, ``optimize --sigma``) is DMP-BBO's exploration, passed through
    to ``dmp_bbo.optimize`` / ``optimize_batch`` and kept in each DMP-BBO record; bad values are errors."""
    import types

    import numpy as np

    from hapticrrt_jax.baselines import dmp_bbo

    seen = []

    def fake(task, *, key=None, keys=None, **kw):
        seen.append(kw.get("sigma", "default"))
        u = np.asarray([task.u0, task.u0])
        r = types.SimpleNamespace(goal_reached=False, run_s=0.1, compile_s=0.2, rollouts=3, updates=1,
                                  control_path=u, haptic_distance=0.0, converged=False,
                                  summary=lambda: {"haptic_distance": 0.0})
        return r if keys is None else [r for _ in keys]

    monkeypatch.setattr(dmp_bbo, "optimize", fake)
    monkeypatch.setattr(dmp_bbo, "optimize_batch", fake)
    out = tmp_path / "s.jsonl"
    recs = bench.run(["pendulum"], ["dmp-bbo", "dmp-bbo-batched", "hapticrrt"], [0], json_path=str(out),
                     dmp_sigma=0.03, budget=200)
    assert seen == [0.03, 0.03]
    by = {r["method"]: r for r in recs}
    assert by["dmp-bbo"]["dmp_sigma"] == by["dmp-bbo-batched"]["dmp_sigma"] == 0.03
    assert "dmp_sigma" not in by["hapticrrt"]
    assert json.loads(out.read_text().splitlines()[0])["dmp_sigma"] == 0.03
    (rec,) = bench.run(["pendulum"], ["dmp-bbo"], [0])
    assert seen[-1] == "default" and rec["dmp_sigma"] is None
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="dmp_sigma"):
            bench.run(["pendulum"], ["dmp-bbo"], [0], dmp_sigma=bad)
    assert main(["optimize", "pendulum", "--sigma", "0.05", "--json"]) == 0
    assert seen[-1] == 0.05
    capsys.readouterr()
    assert main(["bench", "--tasks", "pendulum", "--methods", "dmp-bbo", "--seeds", "1", "--dmp-sigma", "0.07",
                 "--no-progress"]) == 0
    assert seen[-1] == 0.07
    with pytest.raises(SystemExit):
        main(["optimize", "pendulum", "--sigma", "-1"])


# --- faults: torn writes, kills, damaged files, two writers ----------------------------------------

def _fake(task, seed, **_):
    return {"goal_reached": True, "planned_goal": True, "run_s": 0.001, "compile_s": 0.0,
            "haptic_distance": float(seed), "final_error": 0.0, "nodes": 1, "rollouts": None}


def test_a_damaged_line_other_than_the_last_is_an_error_naming_file_and_line(tmp_path):
    f = tmp_path / "x.jsonl"
    good = json.dumps({"task": "t", "method": "m", "seed": 0})
    f.write_text(good + "\n" + "not json\n" + good + "\n")
    with pytest.raises(ValueError, match=r"x\.jsonl, line 2: not a benchmark record"):
        bench.read_jsonl(str(f))
    f.write_text(good + "\n[1, 2]\n")          # JSON, but not a record
    with pytest.raises(ValueError, match="line 2"):
        bench.read_jsonl(str(f))
    f.write_text(good + "\n" + good)           # a whole record without its newline: torn, left out
    assert len(bench.read_jsonl(str(f))) == 1


def test_resume_after_a_kill_at_any_byte_keeps_one_record_per_run(tmp_path, monkeypatch):
    """A kill can stop the records file at any byte: resumed from each of 24 cut points (inside records,
    at their newlines, at the start), the file ends with exactly one record per run, in a strict read."""
    monkeypatch.setitem(bench.METHODS, "fake", _fake)
    full = tmp_path / "full.jsonl"
    bench.run(["pendulum"], ["fake"], 6, json_path=str(full))
    data = full.read_bytes()
    newlines = [i for i, b in enumerate(data) if b == 10]
    cuts = sorted({0, 1, len(data) - 1, len(data)} | {n for n in newlines} | {n + 1 for n in newlines}
                  | {n - 7 for n in newlines} | {newlines[2] + 20})
    assert len(cuts) >= 20
    for cut in cuts:
        f = tmp_path / f"cut{cut}.jsonl"
        f.write_bytes(data[:cut])
        bench.run(["pendulum"], ["fake"], 6, json_path=str(f), resume=True)
        recs = bench.read_jsonl(str(f))
        assert sorted(r["seed"] for r in recs) == list(range(6)), cut
        assert f.read_bytes().endswith(b"\n")


def test_a_second_writer_on_the_same_file_is_refused(tmp_path, monkeypatch):
    fcntl = pytest.importorskip("fcntl")
    monkeypatch.setitem(bench.METHODS, "fake", _fake)
    f = tmp_path / "runs.jsonl"
    bench.run(["pendulum"], ["fake"], 2, json_path=str(f))
    with open(f, "ab") as other:                 # another bench holding the file
        fcntl.flock(other.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(RuntimeError, match="being written by another hapticrrt bench"):
            bench.run(["pendulum"], ["fake"], 4, json_path=str(f), resume=True)
    bench.run(["pendulum"], ["fake"], 4, json_path=str(f), resume=True)   # released: it goes on
    assert sorted(r["seed"] for r in bench.read_jsonl(str(f))) == [0, 1, 2, 3]


_KILLED_BENCH = """
import sys, time
from hapticrrt_jax import bench
def slow(task, seed, **_):
    time.sleep(0.01)
    return {"goal_reached": True, "planned_goal": True, "run_s": 0.01, "compile_s": 0.0,
            "haptic_distance": float(seed), "final_error": 0.0, "nodes": 1, "rollouts": None}
bench.METHODS["slow"] = slow
import os
bench.run(["pendulum"], ["slow"], 120, json_path=sys.argv[1], resume=os.path.exists(sys.argv[1]))
"""


@pytest.mark.slow
def test_bench_killed_with_sigkill_ten_times_then_resumed_loses_and_repeats_nothing(tmp_path):
    import os
    import random
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "b.py"
    script.write_text(_KILLED_BENCH)
    f = tmp_path / "runs.jsonl"
    rng = random.Random(0)
    kills = 0
    for _ in range(10):
        p = subprocess.Popen([sys.executable, str(script), str(f)])
        # once records are being written, kill at a random moment
        t_end = time.time() + 60
        while time.time() < t_end and (not f.exists() or f.stat().st_size == 0) and p.poll() is None:
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.15))
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            kills += 1
        p.wait()
    subprocess.run([sys.executable, str(script), str(f)], check=True)
    recs = bench.read_jsonl(str(f))
    assert kills >= 8
    assert sorted(r["seed"] for r in recs) == list(range(120))

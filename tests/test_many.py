"""plan_many: batches of keys and params as one program, bit for bit the trees plan() grows; devices; bench."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax import bench
from tests.conftest import check_tree_invariants

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TREE_FIELDS = ("z", "u", "W", "logdet", "parent", "dead_end", "phi", "cost", "length", "status", "goal",
               "path", "control_path", "object_path", "forces")
# the paper's planner: trees of hundreds of nodes (goal steering reaches the pendulum's goal in one iteration)
PAPER = dict(goal_steer=0.0)


def assert_same_tree(a, b):
    for f in TREE_FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and x.shape == y.shape, f
        assert np.array_equal(x, y), f"{f} differs (max {np.max(np.abs(x.astype(float) - y.astype(float)))})"
    assert (a.iterations, a.extensions, a.goal_reached) == (b.iterations, b.extensions, b.goal_reached)
    assert a.haptic_distance == b.haptic_distance or (np.isnan(a.haptic_distance) and np.isnan(b.haptic_distance))
    assert a.config["settings"] == b.config["settings"]
    assert a.config["final_key_data"] == b.config["final_key_data"]


def test_plan_many_grows_plans_trees_bit_for_bit_pendulum(pendulum_task):
    seeds = [3, 4, 5]
    b = h.plan_many(pendulum_task, seeds, max_nodes=300, **PAPER)
    assert isinstance(b, h.PlanBatch) and len(b) == 3 and b.size == 3
    assert list(b.indices) == [0, 1, 2] and b.devices == len(jax.devices())
    assert b.state_bytes > 0 and b.run_s > 0
    assert all(isinstance(r, h.PlanResult) for r in b)
    for s, r in zip(seeds, b):
        assert_same_tree(r, h.plan(pendulum_task, key=s, max_nodes=300, **PAPER))
        assert r.config["batch"]["size"] == 3
    check_tree_invariants(pendulum_task, b[1])
    assert b[0].n > 100                        # real trees, not the root
    assert len({r.n for r in b}) > 1 or not np.array_equal(b[0].z, b[1].z)   # seeds give different trees
    # the same call again: the same trees, no compile
    again = h.plan_many(pendulum_task, seeds, max_nodes=300, **PAPER)
    assert again.compile_s == 0.0
    for r, q in zip(b, again):
        assert_same_tree(r, q)


def test_a_batch_of_one_grows_plans_tree(pendulum_task):
    q = h.plan(pendulum_task, key=9, max_nodes=200, **PAPER)
    b = h.plan_many(pendulum_task, [9], max_nodes=200, **PAPER)
    assert len(b) == 1 and b.size == 1 and b.lanes_per_device == 1
    assert h.plan_many(pendulum_task, [9], max_nodes=200, **PAPER).compile_s == 0.0   # its program, compiled once
    assert_same_tree(b[0], q)
    assert b.state_bytes == h.plan_many(pendulum_task, [9, 10], max_nodes=200, **PAPER).state_bytes > 0


def test_plan_many_contact_task_and_key_types():
    task = h.load_task("pendulum_push")
    keys = jax.random.split(jax.random.key(11), 2)
    b = h.plan_many(task, keys, max_nodes=200)
    for k, r in zip(keys, b):
        assert_same_tree(r, h.plan(task, key=k, max_nodes=200))
        check_tree_invariants(task, r)
    # legacy (P, 2) uint32 keys are the same keys
    legacy = np.asarray(jax.random.key_data(keys))
    for r, q in zip(b, h.plan_many(task, legacy, max_nodes=200)):
        assert_same_tree(r, q)


def test_plan_many_over_params_each_lane_its_own_start_and_settings(pendulum_task):
    masses = np.array([0.05, 0.1, 0.2])
    params = {k: (jnp.asarray(masses) if k == "m" else jnp.full((3,), v)) for k, v in pendulum_task.params.items()}
    b = h.plan_many(pendulum_task, 7, params=params, max_nodes=250, **PAPER)   # one key for every lane
    eps = []
    for m, r in zip(masses, b):
        lane_task = pendulum_task.with_params(m=float(m))
        assert_same_tree(r, h.plan(lane_task, key=7, max_nodes=250, **PAPER))
        assert r.config["task"]["params"]["m"] == pytest.approx(m)
        eps.append(float(r.W[0]))
    assert len(set(eps)) == 3                   # each lane's root is its own start
    # keys and params both batched
    b2 = h.plan_many(pendulum_task, [1, 2, 3], params=params, max_nodes=250, **PAPER)
    assert_same_tree(b2[2], h.plan(pendulum_task.with_params(m=0.2), key=3, max_nodes=250, **PAPER))


@pytest.mark.slow
def test_plan_many_vmap_batching_agrees_to_rounding(pendulum_task):
    seeds = [3, 4]
    b = h.plan_many(pendulum_task, seeds, max_nodes=300, batching="vmap", **PAPER)
    for s, r in zip(seeds, b):
        q = h.plan(pendulum_task, key=s, max_nodes=300, **PAPER)
        for f in ("parent", "status", "dead_end", "goal"):
            assert np.array_equal(getattr(r, f), getattr(q, f)), f
        np.testing.assert_allclose(r.z, q.z, rtol=0, atol=1e-9)


def test_plan_many_bad_input(pendulum_task):
    p = pendulum_task.params
    two = {k: jnp.stack([v, v]) for k, v in p.items()}
    with pytest.raises(ValueError, match="disagree on the batch size"):
        h.plan_many(pendulum_task, [1, 2, 3], params=two)
    with pytest.raises(ValueError, match="structure"):
        h.plan_many(pendulum_task, [1, 2], params={"m": jnp.array([0.1, 0.2])})
    bad_leaf = dict(two, m=jnp.array([0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match=r"shape \(P,\)"):
        h.plan_many(pendulum_task, 0, params=bad_leaf)
    with pytest.raises(ValueError, match="needs a batch"):
        h.plan_many(pendulum_task, 3)
    with pytest.raises(ValueError, match="keys must be"):
        h.plan_many(pendulum_task, np.zeros((2, 3), np.int32))
    with pytest.raises(ValueError, match="keys must be"):
        h.plan_many(pendulum_task, [0.5, 1.5])
    with pytest.raises(ValueError, match="empty"):
        h.plan_many(pendulum_task, np.zeros((0,), np.int64))
    with pytest.raises(ValueError, match="batching"):
        h.plan_many(pendulum_task, [1, 2], batching="pmap")
    with pytest.raises(ValueError, match="unknown planner settings"):
        h.plan_many(pendulum_task, [1, 2], bogus=1)
    with pytest.raises(TypeError):
        h.plan_many("pendulum", [1, 2])


TWO_DEVICES = textwrap.dedent("""
    import numpy as np, jax, hapticrrt_jax as h
    assert len(jax.devices()) == 2
    for name, kw in (("pendulum", dict(max_nodes=300, goal_steer=0.0)), ("pendulum_push", dict(max_nodes=200))):
        task = h.load_task(name)
        b = h.plan_many(task, [3, 4, 5], **kw)
        assert b.devices == 2 and b.lanes_per_device == 2 and len(b) == 3, b.summary()
        for s, r in zip([3, 4, 5], b):
            q = h.plan(task, key=s, **kw)
            assert r.n == q.n, (name, s, r.n, q.n)
            for f in ("parent", "status", "dead_end", "goal", "path"):
                assert np.array_equal(getattr(r, f), getattr(q, f)), (name, s, f)
            np.testing.assert_allclose(r.z, q.z, rtol=0, atol=1e-6 * max(1.0, np.abs(q.z).max()))
            np.testing.assert_allclose(r.haptic_distance, q.haptic_distance, rtol=1e-6)
    print("OK")
""")


def _env(**extra):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.update(extra)
    return env


@pytest.mark.slow
def test_plan_many_on_two_host_devices_grows_the_same_trees():
    out = subprocess.run([sys.executable, "-c", TWO_DEVICES], capture_output=True, text=True, timeout=600,
                         env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"))
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("OK")


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _strip(rec):
    """A record's fields that do not depend on timing or on how the batch was split."""
    keep = ("task", "variant", "method", "seed", "mass", "goal_reached", "planned_goal", "nodes", "error")
    out = {k: rec.get(k) for k in keep}
    out["haptic_distance"] = None if rec.get("haptic_distance") is None else round(rec["haptic_distance"], 6)
    return out


@pytest.mark.slow
def test_bench_over_two_processes_merges_to_the_single_process_records(tmp_path):
    args = ["--tasks", "pendulum", "--methods", "hapticrrt-batched,hapticrrt-paper", "--seeds", "3",
            "--seed0", "100", "--budget", "300", "--no-progress"]
    single = tmp_path / "single.jsonl"
    r = subprocess.run([sys.executable, "-m", "hapticrrt_jax.cli", "bench", *args, "--json", str(single)],
                       capture_output=True, text=True, env=_env(), timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    multi = tmp_path / "multi.jsonl"

    def two(extra=()):
        port = _free_port()
        procs = [subprocess.Popen([sys.executable, "-m", "hapticrrt_jax.cli", "bench", *args, "--json", str(multi),
                                   "--coordinator", f"localhost:{port}", "--num-processes", "2",
                                   "--process-id", str(i), *extra],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
                 for i in range(2)]
        outs = [p.communicate(timeout=600) for p in procs]
        for p, (o, e) in zip(procs, outs):
            assert p.returncode == 0, e[-2000:]

    two()
    assert not list(tmp_path.glob("multi.jsonl.part*"))          # merged by process 0
    recs_multi = bench.read_jsonl(str(multi))
    recs_single = bench.read_jsonl(str(single))
    assert len(recs_multi) == len(recs_single) == 6
    key = lambda rec: (rec["method"], rec["seed"])  # noqa: E731
    assert sorted(map(json.dumps, map(_strip, sorted(recs_multi, key=key)))) == \
        sorted(map(json.dumps, map(_strip, sorted(recs_single, key=key))))
    assert {rec["devices"] for rec in recs_multi if rec["method"] == "hapticrrt-batched"} == {2}
    # resume across processes: nothing is run again
    before = multi.read_bytes()
    two(["--resume"])
    assert multi.read_bytes() == before
    # without --resume the file is refused
    r = subprocess.run([sys.executable, "-m", "hapticrrt_jax.cli", "bench", *args, "--json", str(multi)],
                       capture_output=True, text=True, env=_env(), timeout=600)
    assert r.returncode == 1 and "exists" in r.stderr


def test_bench_resume_reads_the_parts_an_interrupted_multiprocess_run_left(tmp_path):
    out = tmp_path / "runs.jsonl"
    done = {"task": "pendulum", "variant": None, "method": "hapticrrt", "seed": 0, "mass": None,
            "goal_reached": True, "planned_goal": True, "run_s": 0.1, "nodes": 14, "haptic_distance": 1.0}
    (tmp_path / "runs.jsonl.part1").write_text(json.dumps(done) + "\n" + '{"task": "pend')   # torn last line
    with pytest.raises(FileExistsError, match="part1"):
        bench.run(["pendulum"], ["hapticrrt"], [0], json_path=str(out))
    recs = bench.run(["pendulum"], ["hapticrrt"], [0, 1], json_path=str(out), resume=True, budget=50)
    assert sorted(r["seed"] for r in recs) == [0, 1]
    assert not (tmp_path / "runs.jsonl.part1").exists()
    assert sorted(r["seed"] for r in bench.read_jsonl(str(out))) == [0, 1]   # seed 0 kept, not run again
    assert [r for r in bench.read_jsonl(str(out)) if r["seed"] == 0][0]["run_s"] == 0.1


def test_bench_batched_records_match_the_sequential_ones():
    recs = bench.run(["pendulum"], ["hapticrrt", "hapticrrt-batched"], [100, 101], budget=300)
    by = {(r["method"], r["seed"]): r for r in recs}
    for s in (100, 101):
        a, b = by[("hapticrrt", s)], by[("hapticrrt-batched", s)]
        assert (a["nodes"], a["goal_reached"], a["haptic_distance"]) == (b["nodes"], b["goal_reached"],
                                                                         b["haptic_distance"])
        assert b["batch"] == 2 and b["batch_run_s"] >= b["run_s"] > 0


def test_distributed_flags_are_checked():
    with pytest.raises(ValueError, match=r"process_id must be in \[0, 2\)"):
        bench.init_distributed("localhost:1234", 2, 2)
    with pytest.raises(ValueError, match=r"process_id"):
        bench.init_distributed("localhost:1234", 2, -1)
    with pytest.raises(ValueError, match="HOST:PORT"):
        bench.init_distributed("localhost", 2, 0)
    from hapticrrt_jax import cli

    assert cli.main(["bench", "--tasks", "pendulum", "--num-processes", "2"]) == 1

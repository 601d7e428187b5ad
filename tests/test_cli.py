"""The command line: plan summaries, files, task files, one-line errors."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax.cli import main


def test_plan_json_and_files(tmp_path, capsys):
    out, png = tmp_path / "tree.npz", tmp_path / "tree.png"
    rc = main(["plan", "pendulum", "--nodes", "400", "--seed", "0", "--json", "--out", str(out),
               "--plot", str(png), "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    for k in ("goal_reached", "nodes", "dead_ends", "haptic_distance", "compile_s", "run_s"):
        assert k in summary
    assert summary["goal_reached"] is True and summary["nodes"] <= 400
    assert isinstance(summary["run_s"], float) and summary["run_s"] > 0
    r = h.load(out)
    assert r.n == summary["nodes"] and r.goal_reached
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_shortcut_and_path_out(tmp_path, capsys):
    from hapticrrt_jax.bench import load_demo

    csv = tmp_path / "path.csv"
    assert main(["plan", "pendulum", "--nodes", "400", "--json", "--no-progress", "--shortcut", "16",
                 "--path-out", str(csv)]) == 0
    summary = json.loads(capsys.readouterr().out)
    sc = summary["shortcut"]
    assert sc["tries"] == 16 and 0 <= sc["accepted"] <= 16 and summary["path_out"] == str(csv)
    assert sc["haptic_distance"] <= sc["planned_haptic_distance"]
    assert abs(sc["planned_haptic_distance"] / summary["haptic_distance"] - 1) < 1e-3   # the tree's vs executed
    u = load_demo(str(csv))                                 # the file is the shortened path, re-executable
    assert u.shape == (sc["path_nodes"], 2) and csv.read_text().startswith("# control path of HapticRRT after")
    ex = h.execute(h.load_task("pendulum"), u)
    assert ex.goal_reached and abs(ex.haptic_distance / sc["haptic_distance"] - 1) < 1e-9
    assert main(["plan", "pendulum", "--nodes", "400", "--no-progress", "--shortcut", "8"]) == 0
    assert "shortcuts: haptic distance" in capsys.readouterr().out


def test_plan_refine_plot_and_path_out(tmp_path, capsys):
    from hapticrrt_jax.bench import load_demo

    csv, png = tmp_path / "path.csv", tmp_path / "refined.png"
    assert main(["plan", "pendulum", "--json", "--no-progress", "--refine", "--path-out", str(csv),
                 "--plot", str(png)]) == 0
    summary = json.loads(capsys.readouterr().out)
    rf = summary["refine"]
    assert rf["haptic_distance"] < rf["start_haptic_distance"] and rf["knots"] == 16 and rf["rounds"] >= rf["kept"]
    u = load_demo(str(csv))                                 # the file is the refined path, re-executable
    assert u.shape == (16, 2) and "refined" in csv.read_text().splitlines()[0]
    ex = h.execute(h.load_task("pendulum"), u)
    assert ex.goal_reached and abs(ex.haptic_distance / rf["haptic_distance"] - 1) < 1e-9
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plan", "pendulum", "--no-progress", "--refine"]) == 0
    assert "refined: haptic distance" in capsys.readouterr().out


def test_plan_human_summary_and_variant(capsys, tmp_path):
    out = tmp_path / "heavy.npz"
    assert main(["plan", "pendulum", "--variant", "heavy", "--nodes", "400", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "pendulum-heavy" in text and "goal reached" in text and "compile" in text
    # planner settings reach the plan (the same compiled program: z_weight and goal_connect are traced)
    assert main(["plan", "pendulum", "--variant", "heavy", "--nodes", "400", "--no-progress", "--full",
                 "--z-weight", "0.5", "--goal-connect", "0.25", "--out", str(out)]) == 0
    saved = h.load(out).config["settings"]
    assert saved["z_weight"] == 0.5 and saved["goal_connect"] == 0.25 and saved["lanes"] == "vmap"
    assert main(["plan", "pendulum", "--nodes", "50", "--no-progress", "--full", "--lanes", "map",
                 "--out", str(out)]) == 0
    assert h.load(out).config["settings"]["lanes"] == "map"


def test_task_file(tmp_path, capsys):
    f = tmp_path / "my_task.py"
    f.write_text(textwrap.dedent("""
        import jax.numpy as jnp
        from hapticrrt_jax import Goal, Settings, Task

        def W(z, u):
            return 0.5 * (z[0] - u[0])**2 + u[1] * jnp.cos(2 * z[0])

        task = Task(potential=W, z0=jnp.array([0.0]), u0=jnp.array([0.0, -0.1]),
                    u_low=jnp.array([-3.0, -1.0]), u_high=jnp.array([3.0, 1.0]),
                    goal=Goal.around(z=[1.0], z_tol=[0.05]), name="bead", settings=Settings(max_nodes=120))
    """))
    assert main(["plan", str(f), "--nodes", "300", "--json", "--no-progress"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["task"] == "bead" and s["nodes"] >= 2
    # without --nodes the budget is the task's settings.max_nodes
    assert main(["plan", str(f), "--full", "--json", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["nodes"] == 120


def test_errors_are_one_line(tmp_path, capsys):
    assert main(["plan", "no_such_task"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hapticrrt: error:") and "no_such_task" in err[0]
    bad = tmp_path / "bad.py"
    bad.write_text("task = 3\n")
    assert main(["plan", str(bad)]) == 1
    assert "does not define" in capsys.readouterr().err


def test_entry_point_exit_code():
    p = subprocess.run([sys.executable, "-m", "hapticrrt_jax.cli", "plan", "nope"], capture_output=True, text=True)
    assert p.returncode == 1
    assert "Traceback" not in p.stderr and p.stderr.count("\n") == 1
    p = subprocess.run([sys.executable, "-m", "hapticrrt_jax.cli", "tasks"], capture_output=True, text=True)
    assert p.returncode == 0 and "pendulum" in p.stdout


def test_builtin_tasks_listed():
    assert "pendulum" in h.builtin_tasks()
    t = h.load_task("pendulum", "heavy")
    assert float(t.params["m"]) == 0.5
    assert np.isclose(float(h.load_task("pendulum").params["m"]), 0.1)


def test_branches_and_plot_on_a_saved_tree(tmp_path, capsys):
    tree = tmp_path / "tree.npz"
    # the paper's planner (--goal-steer 0), whose 400-node tree stays on one turn of the pendulum
    assert main(["plan", "pendulum", "--nodes", "400", "--full", "--goal-steer", "0", "--out", str(tree),
                 "--no-progress"]) == 0
    capsys.readouterr()
    r = h.load(tree)
    assert r.config["source"] == {"task": "pendulum", "variant": None}
    assert main(["branches", str(tree), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert isinstance(out, list) and len(out) == 1  # the spring pendulum has one branch
    b = out[0]
    assert b["nodes"] == r.n and b["goal"] is True
    for k in ("z_min", "z_max"):
        assert len(b[k]) == 1
    assert b["W_min"] == min(r.W) and b["W_max"] == max(r.W)
    assert main(["branches", str(tree)]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"{r.n} nodes, 1 branches") and "branch 0:" in text
    # every picture; ellipses and the manifold backdrop load the task recorded by `plan`
    for kind in ("tree", "manifold", "ellipses", "mesh", "forces", "object"):
        png = tmp_path / f"{kind}.png"
        extra = ["--xy", "0,0"] if kind == "object" else []
        assert main(["plot", str(tree), "--kind", kind, "--out", str(png), *extra]) == 0, kind
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5_000
    assert main(["plot", str(tree), "--kind", "ellipses", "--branch", "3", "--out", str(tmp_path / "x.png")]) == 1
    assert "--branch must be in 0..0" in capsys.readouterr().err


def test_variants_listed_without_importing(tmp_path):
    import importlib
    import subprocess
    import sys

    from hapticrrt_jax._registry import BUILTIN, task_variants

    # the registry's table is each built-in module's own variants
    for name, (module, listed) in BUILTIN.items():
        assert task_variants(name) == sorted(importlib.import_module(module).variants) == sorted(listed)
    # listing them imports no task module
    code = ("import sys, hapticrrt_jax as h; from hapticrrt_jax._registry import task_variants; "
            "[task_variants(n) for n in h.builtin_tasks()]; "
            "print([m for m in sys.modules if m.startswith('hapticrrt_jax.tasks.')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    # a task file's variants (here computed) come from importing it
    f = tmp_path / "computed.py"
    f.write_text(textwrap.dedent("""
        import jax.numpy as jnp
        from hapticrrt_jax import Task
        task = Task(lambda z, u: 0.5 * (z[0] - u[0]) ** 2, z0=jnp.zeros(1), u0=jnp.zeros(1),
                    u_low=-jnp.ones(1), u_high=jnp.ones(1))
        variants = {name: task.replace(name=name) for name in ("a", "b")}
    """))
    assert task_variants(str(f)) == ["a", "b"]


def test_plan_force_limit_option(tmp_path, capsys):
    """--force-limit takes one value or one per control coordinate, reaches the planner's settings,
    and rejects non-positive or non-numeric input; --epsilon and --max-length reach them too."""
    out = tmp_path / "tree.npz"
    rc = main(["plan", "pendulum", "--nodes", "50", "--full", "--force-limit", "0.5,inf", "--out", str(out),
               "--json", "--no-progress"])
    assert rc == 0
    json.loads(capsys.readouterr().out)
    r = h.load(out)
    assert r.config["settings"]["force_limit"] == [0.5, float("inf")]
    assert r.config["settings"]["epsilon"] != 0.07
    rc = main(["plan", "pendulum", "--nodes", "50", "--full", "--epsilon", "0.07", "--max-length", "0.01",
               "--out", str(out), "--json", "--no-progress"])
    assert rc == 0
    json.loads(capsys.readouterr().out)
    settings = h.load(out).config["settings"]
    assert settings["epsilon"] == 0.07 and settings["max_length"] == 0.01
    with pytest.raises(SystemExit):
        main(["plan", "pendulum", "--max-length", "0"])
    assert "max-length" in capsys.readouterr().err
    for bad in ("-1", "1,abc", "0"):
        with pytest.raises(SystemExit):
            main(["plan", "pendulum", "--force-limit", bad])
        assert "force" in capsys.readouterr().err


def test_damaged_foreign_and_missing_tree_files_are_one_line_errors(tmp_path, capsys):
    import numpy as np

    tree = tmp_path / "tree.npz"
    assert main(["plan", "pendulum", "--nodes", "30", "--out", str(tree), "--no-progress"]) == 0
    capsys.readouterr()
    data = tree.read_bytes()
    truncated, foreign, missing = tmp_path / "cut.npz", tmp_path / "foreign.npz", tmp_path / "none.npz"
    truncated.write_bytes(data[: len(data) // 2])
    np.savez(foreign, x=np.zeros(3))
    for f, what in ((truncated, "not a readable .npz"), (foreign, "not a tree saved by hapticrrt_jax"),
                    (missing, "none.npz")):
        for cmd in (["branches", str(f)], ["plot", str(f), "--out", str(tmp_path / "p.png")]):
            assert main(cmd) != 0
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and err[0].startswith("hapticrrt: error:") and what in err[0], (cmd, err)
    with pytest.raises(ValueError, match="not a tree saved"):
        h.load(foreign)


def test_register_task_makes_a_task_loadable_by_name(capsys):
    """register_task: a Task or a factory, with variants; listed, loaded, planned from the CLI; bad input."""
    import jax.numpy as jnp

    from hapticrrt_jax import _registry

    def make(k=1.0):
        return h.Task(lambda z, u: 0.5 * k * (z[0] - u[0]) ** 2 + 0.5 * u[0] ** 2, z0=jnp.zeros(1), u0=jnp.zeros(1),
                      u_low=-jnp.ones(1), u_high=jnp.ones(1), name=f"spring{k}")

    calls = []
    try:
        h.register_task("spring", make(), variants={"stiff": lambda: calls.append(1) or make(4.0)})
        assert "spring" in h.builtin_tasks()
        assert h.load_task("spring").name == "spring1.0"
        assert calls == []  # a factory runs only when its variant is loaded
        assert h.load_task("spring", "stiff").name == "spring4.0" and calls == [1]
        assert _registry.task_variants("spring") == ["stiff"]
        with pytest.raises(ValueError, match="no variant"):
            h.load_task("spring", "soft")
        assert main(["tasks"]) == 0
        assert "spring  (variants: stiff)" in capsys.readouterr().out
        assert main(["plan", "spring", "--nodes", "20", "--full", "--no-progress", "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["nodes"] == 20
        h.register_task("broken", lambda: 3)
        with pytest.raises(ValueError, match="gave a int"):
            h.load_task("broken")
        with pytest.raises(ValueError, match="built-in"):
            h.register_task("pendulum", make())
        with pytest.raises(ValueError, match="not a path"):
            h.register_task("my/task.py", make())
        with pytest.raises(TypeError, match="callable"):
            h.register_task("x", 3)
    finally:
        _registry._REGISTERED.clear()

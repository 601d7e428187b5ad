"""Settings: one frozen, validated object; a task's own; plan's keyword overrides; the resolved numbers."""

import dataclasses
import json
import math

import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax._settings import FIELDS, STATIC, Resolved, resolve, settings_for


def test_defaults_are_the_documented_ones_and_the_object_is_frozen_and_hashable():
    s = h.Settings()
    assert (s.batch, s.rtol, s.atol, s.solver, s.max_steps, s.polish_iters, s.lanes, s.connect) == \
        (32, 1e-5, 1e-8, "dopri5", 64, 2, "vmap", 64)
    assert s.epsilon is None and s.goal_steer is None and s.force_limit == math.inf
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.epsilon = 1.0
    assert hash(h.Settings(sigma=[[1.0, 0.0], [0.0, 2.0]], z_dims=[0, 2])) == \
        hash(h.Settings(sigma=((1.0, 0.0), (0.0, 2.0)), z_dims=(0, 2)))      # lists become tuples
    assert set(STATIC) <= set(FIELDS)
    json.dumps(h.Settings(force_limit=[1.0, 2.0], sigma=[1.0, 2.0]).to_dict())


@pytest.mark.parametrize("bad, match", [
    (dict(epsilon=-1.0), "epsilon"), (dict(epsilon=math.inf), "epsilon"), (dict(lam=0.0), "lam"),
    (dict(batch=0), "batch"), (dict(max_steps=0), "max_steps"), (dict(max_nodes=0), "max_nodes"),
    (dict(goal_steer=1.5), "goal_steer"), (dict(goal_bias=-0.1), "goal_bias"), (dict(solver="euler"), "solver"),
    (dict(lanes="pmap"), "lanes"), (dict(force_limit=[1.0, -1.0]), "force_limit"), (dict(eta=-1.0), "eta"),
    (dict(stall_rejections=0.5), "stall_rejections"), (dict(domain_radius=0.0), "domain_radius"),
    (dict(phi_tol=-1e-3), "phi_tol"), (dict(sigma=np.ones((2, 2, 2))), "sigma"), (dict(rtol=0.0), "rtol"),
])
def test_bad_values_fail_on_construction(bad, match):
    with pytest.raises(ValueError, match=match):
        h.Settings(**bad)


def test_replace_changes_fields_ignores_none_and_refuses_unknown_names():
    s = h.Settings(epsilon=0.5)
    assert s.replace(batch=8) == h.Settings(epsilon=0.5, batch=8)
    assert s.replace(epsilon=None) is s
    with pytest.raises(ValueError, match="unknown planner settings: \\['bogus'\\]"):
        s.replace(bogus=1)
    with pytest.raises(ValueError, match="batch"):
        s.replace(batch=-2)


def test_task_dependent_checks_when_resolved(fold_task):
    assert fold_task.K == 2 and fold_task.N == 1
    with pytest.raises(ValueError, match=r"sigma must have shape \(2,\)"):
        resolve(h.Settings(sigma=[1.0, 2.0, 3.0]), fold_task, 10)
    with pytest.raises(ValueError, match="force_limit"):
        resolve(h.Settings(force_limit=[1.0, 2.0, 3.0]), fold_task, 10)
    with pytest.raises(ValueError, match="z_dims"):
        resolve(h.Settings(z_dims=[5]), fold_task, 10)
    with pytest.raises(TypeError, match="Settings"):
        fold_task.replace(settings={"epsilon": 1.0})
    with pytest.raises(TypeError, match="Settings"):
        h.plan(fold_task, key=0, settings={"epsilon": 1.0})


def test_resolved_numbers_round_trip_and_separate_the_static_part(fold_task):
    r = settings_for(fold_task, 100)
    assert Resolved.from_dict(json.loads(json.dumps(r.to_dict()))) == r
    st = dict(r.static)
    assert st["batch"] == 32 and st["solver"] == "dopri5" and st["steering"] is False
    # a traced value does not change the static part; a static one does
    assert settings_for(fold_task, 100, epsilon=2 * r.epsilon).static == r.static
    assert settings_for(fold_task, 100, batch=8).static != r.static


def test_plan_uses_the_tasks_settings_a_given_object_whole_and_keywords_over_either(fold_task):
    eps = settings_for(fold_task, 10).epsilon
    t = fold_task.replace(settings=h.Settings(epsilon=2 * eps, batch=8))
    kw = dict(max_nodes=60, stop_at_goal=False)
    own = h.plan(t, key=3, **kw)
    assert own.config["settings"]["epsilon"] == 2 * eps and own.config["settings"]["batch"] == 8
    # a given Settings replaces the task's whole: the default batch again
    given = h.plan(t, key=3, settings=h.Settings(epsilon=3 * eps), **kw)
    assert given.config["settings"]["epsilon"] == 3 * eps and given.config["settings"]["batch"] == 32
    # keywords change single fields over the task's settings; the same tree as the same Settings
    over = h.plan(t, key=3, epsilon=3 * eps, **kw)
    assert over.config["settings"]["batch"] == 8 and over.config["settings"]["epsilon"] == 3 * eps
    same = h.plan(fold_task, key=3, settings=h.Settings(epsilon=3 * eps, batch=8), **kw)
    np.testing.assert_array_equal(over.z, same.z)
    with pytest.raises(ValueError, match="unknown planner settings"):
        h.plan(t, key=0, epsilonn=1.0)

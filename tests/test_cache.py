"""The persistent compilation cache: turning it on and off, and planners stored in it."""

import glob
import os
import stat

import jax
import pytest

import hapticrrt_jax as h
from hapticrrt_jax import _cache
from hapticrrt_jax.cli import main


@pytest.fixture
def restore_cache_dir():
    before = h.compilation_cache_dir()
    yield
    if before is None:
        h.disable_compilation_cache()
    else:
        h.enable_compilation_cache(before)


def test_enable_creates_a_private_folder_and_switches(tmp_path, restore_cache_dir):
    a, b = tmp_path / "a" / "xla", tmp_path / "b"
    assert h.enable_compilation_cache(a) == str(a)
    assert h.compilation_cache_dir() == str(a) == jax.config.jax_compilation_cache_dir
    assert stat.S_IMODE(os.stat(a).st_mode) & 0o077 == 0  # JAX runs what it loads from there
    assert h.enable_compilation_cache(b) == str(b)
    h.disable_compilation_cache()
    assert h.compilation_cache_dir() is None
    assert os.path.isdir(a)  # the files stay


def test_default_folder_comes_from_the_environment(tmp_path, monkeypatch, restore_cache_dir):
    monkeypatch.setenv(_cache.CACHE_ENV, str(tmp_path / "env"))
    assert _cache.default_cache_dir() == str(tmp_path / "env")
    assert h.enable_compilation_cache() == str(tmp_path / "env")  # over the folder already set
    monkeypatch.delenv(_cache.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _cache.default_cache_dir() == str(tmp_path / "xdg" / "hapticrrt_jax" / "xla")
    assert h.enable_compilation_cache() == str(tmp_path / "env")  # no env: the folder in use stays


def test_a_file_in_the_way_is_an_error(tmp_path, restore_cache_dir):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        h.enable_compilation_cache(f)


@pytest.mark.slow
def test_cli_stores_the_planner_in_the_cache_and_no_cache_turns_it_off(tmp_path, restore_cache_dir):
    folder = tmp_path / "cache"
    # a capacity no other test uses (1100 nodes: the 1536-row rung), so the program is compiled
    # (and stored) here
    argv = ["plan", "pendulum", "--nodes", "1100", "--no-progress", "--json", "--cache-dir", str(folder)]
    assert main(argv) == 0
    assert h.compilation_cache_dir() == str(folder)
    assert glob.glob(str(folder / "jit_grow_fn-*"))  # the planner (7 s to compile) was stored
    assert main(["plan", "pendulum", "--nodes", "50", "--no-progress", "--json", "--no-cache"]) == 0
    assert h.compilation_cache_dir() is None

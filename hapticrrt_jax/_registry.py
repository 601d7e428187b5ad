"""Finding tasks: built-in names (the ``hapticrrt_jax.tasks`` package) or task files."""

from __future__ import annotations

import importlib
import importlib.resources
import importlib.util
import os
import sys

from ._task import Task


def builtin_tasks() -> list[str]:
    """Names of the built-in tasks (files of ``hapticrrt_jax.tasks``)."""
    root = importlib.resources.files("hapticrrt_jax.tasks")
    names = []
    for entry in root.iterdir():
        n = entry.name
        if n.endswith(".py") and not n.startswith("_"):
            names.append(n[:-3])
    return sorted(names)


def _is_file_spec(name_or_path: str) -> bool:
    return name_or_path.endswith(".py") or os.sep in name_or_path or os.path.exists(name_or_path)


def task_source(name_or_path: str) -> str:
    """What loads the task again from another folder: a built-in name as is, a task file as its absolute path."""
    return os.path.abspath(name_or_path) if _is_file_spec(name_or_path) else name_or_path


def _load_module(name_or_path: str):
    if _is_file_spec(name_or_path):
        path = os.path.abspath(name_or_path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"task file not found: {name_or_path}")
        mod_name = "hapticrrt_user_task_" + os.path.splitext(os.path.basename(path))[0]
        spec = importlib.util.spec_from_file_location(mod_name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module
        try:
            spec.loader.exec_module(module)
        except Exception:
            sys.modules.pop(mod_name, None)
            raise
        return module
    if name_or_path not in builtin_tasks():
        raise ValueError(f"unknown task {name_or_path!r}: not a file, and not one of the built-in "
                         f"tasks {builtin_tasks()}")
    return importlib.import_module(f"hapticrrt_jax.tasks.{name_or_path}")


def load_task(name_or_path: str, variant: str | None = None) -> Task:
    """A task by built-in name (``"pendulum"``) or by the path of a task file.

    A task file defines a module-level ``task`` (a :class:`Task`); it may also
    define ``variants``, a dict of named Tasks, selected with ``variant``.
    """
    module = _load_module(name_or_path)
    if variant is not None:
        variants = getattr(module, "variants", None) or {}
        if variant not in variants:
            raise ValueError(f"task {name_or_path!r} has no variant {variant!r}; "
                             f"variants: {sorted(variants)}")
        task = variants[variant]
    else:
        task = getattr(module, "task", None)
    if not isinstance(task, Task):
        raise ValueError(f"{name_or_path!r} does not define a module-level `task` (a hapticrrt_jax.Task)")
    return task


def _literal_variant_names(path: str) -> list[str] | None:
    """The string keys of a module-level ``variants = {...}`` dict literal, read without running the file."""
    import ast

    try:
        with open(path, encoding="utf-8") as fh:
            tree = ast.parse(fh.read(), filename=path)
    except (OSError, SyntaxError):
        return None
    found = None
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, ast.AnnAssign) and node.value is not None else []
        if any(isinstance(t, ast.Name) and t.id == "variants" for t in targets):
            if not isinstance(node.value, ast.Dict):
                return None  # computed: only running the file tells
            keys = node.value.keys
            if not all(isinstance(k, ast.Constant) and isinstance(k.value, str) for k in keys):
                return None
            found = [k.value for k in keys]
    return [] if found is None else found


def task_variants(name_or_path: str) -> list[str]:
    """Names of the variants a task file defines (may be empty).

    Read from the file's ``variants = {"name": ..., ...}`` literal when it is
    one (no import: a contact task's import compiles its start check, ~10-30
    s); otherwise the file is imported.
    """
    if name_or_path in builtin_tasks():
        path = os.fspath(importlib.resources.files("hapticrrt_jax.tasks") / f"{name_or_path}.py")
    else:
        path = os.path.abspath(name_or_path)
    names = _literal_variant_names(path) if os.path.isfile(path) else None
    if names is not None:
        return sorted(names)
    return sorted(getattr(_load_module(name_or_path), "variants", {}) or {})

"""Built-in tasks of hapticrrt_jax: one potential per file (installed as hapticrrt_jax.tasks)."""

"""Baselines the paper compares HapticRRT with.

``dmp_bbo``: Dynamic Movement Primitives tuned by black-box optimisation
(pure JAX + optax). ``atlas``: OMPL's AtlasRRT on the pendulum's kinematic
contact constraint (needs the optional extra ``atlas``: ``pip install
hapticrrt_jax[atlas]``). Neither is imported by ``hapticrrt_jax`` itself.
"""

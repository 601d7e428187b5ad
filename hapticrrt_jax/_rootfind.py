"""A bracketed, derivative-free root finder for the extension's event (Illinois method).

Why not optimistix's ``Bisection``: each iteration evaluates the obstacle margin
(two Hessians and two Cholesky factors of ``Wzz``) for every lane of the batch,
and bisection needs ~30 halvings to locate the event to 1e-10 in arc length.
The Illinois variant of regula falsi converges superlinearly on smooth
margins and, like bisection, never leaves the bracket (measured: the whole
extension ~41 -> ~31-33 us per lane at B = 32 on the pendulum). Why not
``optimistix.Newton``: it needs the margin's derivative in t (third
derivatives of W) and failed to converge on the steep log-det margin just
before a fold.

Convention (as ``Bisection(flip=True)``): ``f(lower) > 0 >= f(upper)``. The
value returned is the end of the final bracket on the positive side, so the
event state it gives is always on the safe side of the event (the margin is in
``[0, ftol]``), or ``upper`` when ``f(upper) == 0`` exactly.
"""

from __future__ import annotations

from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx


class _State(eqx.Module):
    a: Any       # positive side
    b: Any       # non-positive side
    fa: Any      # value used for the secant at a (halved by the Illinois rule)
    fb: Any
    fa_true: Any  # f(a) itself
    side: Any    # which end moved last: +1 a, -1 b, 0 none
    k: Any       # evaluations so far: 0 and 1 are f(lower) and f(upper)


class Illinois(optx.AbstractRootFinder):
    """Illinois regula falsi on ``[options["lower"], options["upper"]]``.

    Stops when the bracket is below ``atol + rtol |upper|`` or when the
    positive end's value is at most ``ftol``.

    ``init`` evaluates nothing: the first two steps evaluate the two ends of
    the bracket, every later step the secant point. So ``fn`` appears once in
    the compiled program (in ``step``) instead of three times; for the
    extension's event, whose every evaluation holds two Hessians of the
    potential, that removes four Hessians from the planner's program (the
    same evaluations run as before).
    """

    rtol: float
    atol: float
    ftol: float
    norm: ClassVar = jnp.abs

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        a = jnp.asarray(options["lower"], f_struct.dtype)
        b = jnp.asarray(options["upper"], f_struct.dtype)
        nan = jnp.full(f_struct.shape, jnp.nan, f_struct.dtype)
        return _State(a=a, b=b, fa=nan, fb=nan, fa_true=nan, side=jnp.asarray(0), k=jnp.asarray(0))

    def step(self, fn, y, args, options, state, tags):
        a, b, fa, fb = state.a, state.b, state.fa, state.fb
        denom = fa - fb
        c = jnp.where(denom != 0, (b * fa - a * fb) / jnp.where(denom != 0, denom, 1.0), 0.5 * (a + b))
        lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
        c = jnp.where(jnp.isfinite(c) & (c > lo) & (c < hi), c, 0.5 * (a + b))
        first, second = state.k == 0, state.k == 1
        x = jnp.where(first, a, jnp.where(second, b, c))
        fc, aux = fn(x, args)
        pos = fc > 0
        # c replaces the end of its sign; the Illinois rule halves the value
        # kept at the other end when the same end moves twice in a row.
        new_a = jnp.where(pos, c, a)
        new_fa = jnp.where(pos, fc, jnp.where(state.side == -1, 0.5 * fa, fa))
        new_b = jnp.where(pos, b, c)
        new_fb = jnp.where(pos, jnp.where(state.side == 1, 0.5 * fb, fb), fc)
        side = jnp.where(pos, 1, -1)
        new = _State(a=new_a, b=new_b, fa=new_fa, fb=new_fb, fa_true=jnp.where(pos, fc, state.fa_true),
                     side=side, k=state.k + 1)
        at_a = _State(a=a, b=b, fa=fc, fb=fb, fa_true=fc, side=state.side, k=state.k + 1)
        at_b = _State(a=a, b=b, fa=fa, fb=fc, fa_true=state.fa_true, side=state.side, k=state.k + 1)
        pick = lambda p, q, r: jnp.where(first, p, jnp.where(second, q, r))  # noqa: E731
        return x, jax.tree_util.tree_map(pick, at_a, at_b, new), aux

    def terminate(self, fn, y, args, options, state, tags):
        small = jnp.abs(state.b - state.a) < self.atol + self.rtol * jnp.abs(state.b)
        close = (state.fa_true >= 0) & (state.fa_true <= self.ftol)
        known = state.k >= 2
        return known & (small | close | (state.fb == 0)), optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return jnp.where(state.fb == 0, state.b, state.a), aux, {}

"""`core.loop`, the driver loop of every solver: histories, status codes, the iteration cap,
non-finite iterations, and the same results under jit and vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxadmm.core import loop
from jaxadmm.core.status import Status


def halving(tol=1e-3, nan_at=None, fail_at=None):
    """x ← x/2, converged when |x| ≤ tol; NaN at iteration nan_at; failed at fail_at."""

    def step(x, i):
        new = x / 2
        if nan_at is not None:
            new = jnp.where(i == nan_at, jnp.nan, new)
        failed = False if fail_at is None else i == fail_at
        record = {"x": new, "i": i}
        return loop.Step(new, record, jnp.abs(new) <= tol, failed, jnp.isfinite(new))

    return step


RECORD = {"x": jax.ShapeDtypeStruct((), jnp.float64), "i": jax.ShapeDtypeStruct((), jnp.int32)}


def run(x0, step, max_iterations=20, **kw):
    return loop.iterate(step, jnp.float64(x0), RECORD, max_iterations, **kw)


def test_converges_and_fills_the_history_past_the_end_with_nan():
    out = run(1.0, halving(tol=1e-3))  # 2^-10 ≤ 1e-3 < 2^-9
    assert int(out.status) == Status.CONVERGED and int(out.iteration) == 10
    assert float(out.state) == 2.0**-10
    np.testing.assert_array_equal(out.history["x"][:10], 2.0 ** -np.arange(1, 11))
    assert np.all(np.isnan(out.history["x"][10:]))
    # integer leaves: zero past the end
    np.testing.assert_array_equal(out.history["i"], np.r_[np.arange(10), np.zeros(10)])
    assert out.history["i"].dtype == jnp.int32 and out.status.dtype == jnp.int32


def test_cap_and_limit_give_max_iterations():
    out = run(1.0, halving(tol=0.0), max_iterations=5)
    assert int(out.status) == Status.MAX_ITERATIONS and int(out.iteration) == 5
    out = run(1.0, halving(tol=0.0), max_iterations=5, limit=jnp.int32(3))
    assert int(out.status) == Status.MAX_ITERATIONS and int(out.iteration) == 3
    assert np.all(np.isnan(out.history["x"][3:]))
    # a limit above the cap is the cap
    out = run(1.0, halving(tol=0.0), max_iterations=5, limit=jnp.int32(50))
    assert int(out.iteration) == 5


def test_non_finite_step_keeps_the_last_finite_iterate_and_records_itself():
    out = run(1.0, halving(tol=0.0, nan_at=3))
    assert int(out.status) == Status.NONFINITE and int(out.iteration) == 4
    assert float(out.state) == 2.0**-3  # the iterate of iteration 2
    assert np.isnan(out.history["x"][3])  # the non-finite iteration is in the history
    # `last`: the latest record (NaN here), not the kept state
    assert np.isnan(float(loop.last(out.history["x"], out, jnp.float64(1.0))))


def test_non_finite_state_taken_as_it_is_without_keep_finite():
    out = run(1.0, halving(tol=0.0, nan_at=3), keep_finite=False)
    assert int(out.status) == Status.NONFINITE and np.isnan(float(out.state))


def test_failure_code_and_non_finite_start():
    out = run(1.0, halving(tol=0.0, fail_at=2), failure=Status.LINE_SEARCH_FAILED)
    assert int(out.status) == Status.LINE_SEARCH_FAILED and int(out.iteration) == 3
    out = run(1.0, halving(tol=0.0), finite=False)
    assert int(out.status) == Status.NONFINITE and int(out.iteration) == 0
    assert np.all(np.isnan(out.history["x"]))
    assert float(loop.last(out.history["x"], out, jnp.float64(7.0))) == 7.0


def test_pieces_one_iteration_at_a_time_equal_iterate():
    step = halving(tol=1e-3)
    s = loop.init(jnp.float64(1.0), loop.buffers(RECORD, 20))
    while bool(loop.running(s)):
        s = loop.advance(step, s)
    s = loop.finish(s)
    ref = run(1.0, step)
    for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(ref)):
        np.testing.assert_array_equal(a, b)


def test_jit_and_vmap_lanes_stop_independently():
    step = halving(tol=1e-3)

    @jax.jit
    def solve(x0, limit):
        return loop.iterate(step, x0, RECORD, 20, limit=limit)

    x0 = jnp.array([1.0, 1e-4, 8.0, 2.0])
    limit = jnp.array([20, 20, 20, 2], jnp.int32)
    batched = jax.vmap(solve)(x0, limit)
    for j in range(x0.shape[0]):
        one = run(float(x0[j]), step, limit=limit[j])
        for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(one)):
            np.testing.assert_array_equal(a[j], b)
    np.testing.assert_array_equal(batched.iteration, [10, 1, 13, 2])


@pytest.mark.parametrize("fill", [np.nan, 0.0])
def test_buffers_shapes_and_fill(fill):
    rec = (jnp.zeros((2, 3), jnp.float32), jax.ShapeDtypeStruct((4,), jnp.int32), None)
    a, b, c = loop.buffers(rec, 5, fill=fill)
    assert a.shape == (5, 2, 3) and a.dtype == jnp.float32 and b.shape == (5, 4)
    assert c is None and np.all(b == 0)
    np.testing.assert_array_equal(a, np.full((5, 2, 3), fill, np.float32))

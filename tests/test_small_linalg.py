"""robot/small_linalg.py: the CPU Cholesky lowering (installed with the robot module,
equal to LAPACK's factor, no custom call for MJX-sized matrices, and the program that
hung with LAPACK's batched potrf, two independent factorisations of 945 matrices per
step of a scan on a 2-core machine, now ends); the unrolled triangular solves against
LAPACK's in every form, HLMC_LINALG=unrolled's programs without custom calls, an MJX
step equal in all modes, HLMC_LINALG's default per platform (unrolled on a GPU), and a
bad HLMC_LINALG refused in one line."""

import itertools
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hybrid_lmc_jax.robot.model  # noqa: F401  (installs the lowering)
from hybrid_lmc_jax.robot import small_linalg


def _spd(n, batch=5, seed=0):
    m = np.random.default_rng(seed).normal(size=(batch, n, n))
    return m @ np.swapaxes(m, 1, 2) + n * np.eye(n)


def test_the_factor_equals_numpys_and_needs_no_custom_call():
    a = _spd(10).astype(np.float32)
    got = jax.jit(jnp.linalg.cholesky)(a)
    np.testing.assert_allclose(got, np.linalg.cholesky(a.astype(np.float64)), rtol=1e-5,
                               atol=1e-5)
    assert "custom_call" not in jax.jit(jnp.linalg.cholesky).lower(a).as_text()
    for fun in (small_linalg.cholesky_unrolled, small_linalg.cholesky_entries):
        np.testing.assert_allclose(fun(_spd(4)), np.linalg.cholesky(_spd(4)), rtol=1e-6)


def test_large_matrices_keep_lapack():
    n = small_linalg.MAX_UNROLLED + 1
    a = jnp.asarray(_spd(n, batch=1), jnp.float32)
    assert "custom_call" in jax.jit(jnp.linalg.cholesky).lower(a).as_text()


def test_not_positive_definite_gives_nan():
    got = np.asarray(jax.jit(jnp.linalg.cholesky)(-jnp.eye(3)))
    assert np.all(np.isnan(np.diag(got)))


HANG = textwrap.dedent("""
    import jax, jax.numpy as jnp
    import hybrid_lmc_jax.robot.model
    def step(c, _):
        a, b = c
        s1 = jnp.tanh(a) @ jnp.swapaxes(jnp.tanh(a), 1, 2) + 10 * jnp.eye(10)
        s2 = jnp.sin(b) @ jnp.swapaxes(jnp.sin(b), 1, 2) + 10 * jnp.eye(10)
        return (a + 1e-3 * jnp.linalg.cholesky(s1), b + 1e-3 * jnp.linalg.cholesky(s2)), None
    f = jax.jit(lambda c: jax.lax.scan(step, c, None, length=200)[0])
    x = jax.random.normal(jax.random.PRNGKey(0), (945, 10, 10))
    for _ in range(3):
        jax.block_until_ready(f((x, x + 1.0)))
    print("ended")
""")


def test_two_concurrent_batched_factorisations_end():
    # with jaxlib's LAPACK lowering this program hung in every try on the 2-core CPU
    out = subprocess.run([sys.executable, "-c", HANG], capture_output=True, text=True,
                         timeout=240)
    assert out.returncode == 0 and "ended" in out.stdout, out.stderr[-2000:]


@pytest.mark.parametrize("left_side, lower, transpose_a, unit_diagonal",
                         list(itertools.product((True, False), repeat=4)))
def test_unrolled_triangular_solve_equals_lax(left_side, lower, transpose_a, unit_diagonal):
    rng = np.random.default_rng(3)
    # both triangles filled: only the one named by `lower` may be read
    a = (rng.normal(size=(4, 6, 6)) + 6 * np.eye(6)).astype(np.float32)
    b = rng.normal(size=(4, 6, 2) if left_side else (4, 2, 6)).astype(np.float32)
    kw = dict(left_side=left_side, lower=lower, transpose_a=transpose_a, conjugate_a=False,
              unit_diagonal=unit_diagonal)
    want = jax.lax.linalg.triangular_solve(a, b, **kw)
    for entries in (False, True):
        got = small_linalg.triangular_solve_unrolled(a, b, entries=entries, **kw)
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5)


def _cho_solve(a, b):
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b)


def test_unrolled_mode_lowers_cho_solve_without_custom_calls(monkeypatch):
    a = _spd(10).astype(np.float32)
    b = np.random.default_rng(1).normal(size=(5, 10, 3)).astype(np.float32)
    want = np.linalg.solve(a.astype(np.float64), b)
    for mode, calls in (("auto", True), ("library", True), ("unrolled", False),
                        ("unrolled_entries", False)):  # auto: LAPACK's solves on the CPU
        monkeypatch.setenv(small_linalg.ENV, mode)
        f = jax.jit(lambda a, b: _cho_solve(a, b))  # a new function: lowered in this mode
        assert ("custom_call" in f.lower(a, b).as_text()) is calls, mode
        np.testing.assert_allclose(f(a, b), want, rtol=1e-4, atol=1e-5)


def test_an_mjx_step_is_the_same_in_every_mode(monkeypatch):
    from hybrid_lmc_jax.envs.satyrr_env import SatyrrEnv

    env = SatyrrEnv()
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    act = jnp.full((4, env.action_size), 0.3)
    out = {}
    for mode in ("library", "unrolled", "unrolled_entries"):  # auto is one of them
        monkeypatch.setenv(small_linalg.ENV, mode)

        def ticks(s, a):  # env._step, not the jitted env.step: lowered afresh per mode
            s = jax.lax.fori_loop(0, 3, lambda _, s: jax.vmap(env._step)(s, a), s)
            return s.pipeline_state.qvel, s.obs

        out[mode] = jax.jit(ticks)(states, act)
    for mode in ("unrolled", "unrolled_entries"):
        for got, want in zip(out[mode], out["library"], strict=True):
            assert np.all(np.isfinite(got))
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_a_bad_mode_is_one_clear_error(monkeypatch):
    from hybrid_lmc_jax import xla_options

    monkeypatch.setenv(small_linalg.ENV, "fast")
    with pytest.raises(ValueError, match="HLMC_LINALG must be one of auto, library, "
                                         "unrolled, unrolled_entries, got 'fast'"):
        xla_options.checked()
    assert xla_options.describe().endswith("; HLMC_LINALG=fast")  # recorded, not raised
    monkeypatch.setenv(small_linalg.ENV, "unrolled")
    assert xla_options.describe().endswith("; HLMC_LINALG=unrolled")


def test_auto_is_unrolled_on_a_gpu_and_lapacks_solves_on_the_cpu(monkeypatch):
    from hybrid_lmc_jax import xla_options as X

    for name in (small_linalg.ENV, X.ENV, X.AHEAD_ENV):
        monkeypatch.delenv(name, raising=False)
    assert X.linalg_mode() == "auto"
    assert [X.linalg_effective(p) for p in ("cpu", "gpu", "cuda")] == [
        "library", "unrolled", "unrolled"]
    assert "HLMC_LINALG" not in X.describe()  # this CPU: the library's solves
    monkeypatch.setattr(X, "_backend", lambda: "gpu")
    assert X.describe() == "XLA defaults (defaults); HLMC_LINALG=unrolled"
    monkeypatch.setenv(small_linalg.ENV, "library")  # the GPU's libraries, on request
    assert X.linalg_effective("cuda") == "library" and "HLMC_LINALG" not in X.describe()

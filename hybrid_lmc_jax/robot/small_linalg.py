"""MJX's small factorisations and triangular solves as array ops instead of library calls.

One MJX step factors nv x nv matrices (nv = 10 for SATYRR) several times: the mass matrix
in ``smooth.factor_m``, the Newton solver's Hessian at every solver iteration, the
``implicitfast`` integrator's M - dt dqfrc/dqvel; each factor is then used by two
triangular solves (``cho_solve``). :func:`install` registers lowerings of
``jax.lax.linalg.cholesky`` and ``triangular_solve`` that write these out for matrices
of at most :data:`MAX_UNROLLED` rows (batched over any leading axes; XLA fuses them
with their neighbours, no custom call) and keep the library's lowering for larger ones.

Two reasons, one per platform:

- **CPU (always, the Cholesky):** jaxlib's CPU Cholesky (``lapack_spotrf_ffi``) splits a
  batch of matrices over the intra-op thread pool (``ParallelBatchMap``) and waits for
  its parts. XLA's CPU runtime may run an MJX step's independent factorisations at the
  same time, each on a pool thread; on a 2-core machine both threads of the pool then
  wait for parts that no free thread is left to run, forever. Seen here:
  `experiments/residual_headroom.py` on the satyrr plant (945 envs in one program) hung
  three times at the same place with both pool threads in ``ParallelBatchMap``, and a
  two-factorisation ``lax.scan`` of 945 batched 10 x 10 matrices hangs every time
  (``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` made the small case pass but not
  the real one).
- **GPU (with ``HLMC_LINALG=unrolled``):** on a GPU each factorisation is cuSOLVER's
  batched ``potrf`` and each solve cuBLAS's batched ``trsm``, every one with its own
  pointer-array kernels and operand copies: one H200 profile of a 512-env training
  iteration counted 32 ``potrf``, 64 ``trsm`` and 128 ``MakeBatchPointers`` kernels
  (~460 us of its ~4,570 us of device work, `experiments/results/gpu_h200/
  profiles_5df917f/iteration_profile.md`). Unrolled they are a few fused loops.

:data:`ENV` (``HLMC_LINALG``) picks, per process: ``library`` (the default) keeps the
libraries on a GPU and unrolls only the CPU's Cholesky; ``unrolled`` unrolls the
Cholesky and the triangular solves on every platform. The value is read when a program
is lowered; :func:`checked` validates it up front (a bad value is one line). The
factors and solutions equal the libraries' to float32 rounding (tests/test_small_linalg.py).
It is installed when :mod:`hybrid_lmc_jax.robot.model` (the one module that holds MJX)
is imported, so every program of the package that steps MJX uses it.
"""

from __future__ import annotations

import os

import jax.numpy as jnp

MAX_UNROLLED = 32  # rows; MJX's SATYRR matrices are nv x nv with nv = 10
ENV = "HLMC_LINALG"
MODES = ("library", "unrolled")

_installed = False


def mode() -> str:
    """``HLMC_LINALG``'s value (``library`` when unset); a ValueError for any other."""
    m = os.environ.get(ENV, "library").strip().lower()
    if m not in MODES:
        raise ValueError(f"{ENV} must be one of {', '.join(MODES)}, got {m!r}")
    return m


def checked() -> str:
    """:func:`mode`, for a command to call before it traces anything."""
    return mode()


def cholesky_unrolled(a):
    """Lower Cholesky factor L (L L^T = a) of the last two axes of ``a`` (n <= ~32):
    column j is (a[:, j] - L[:, :j] L[j, :j]) / L[j, j] on and below the diagonal, zero
    above. A matrix that is not positive definite gets NaNs from its first failing
    column on (the libraries' lowerings make the whole matrix NaN)."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    cols = []
    for j in range(n):
        v = a[..., :, j]
        for col in cols:
            v = v - col * col[..., j:j + 1]
        d = jnp.sqrt(v[..., j:j + 1])
        cols.append(jnp.where(rows >= j, v / d, 0.0))
    return jnp.stack(cols, axis=-1)


def _substitute(t, b, lower: bool, unit_diagonal: bool):
    """x with t x = b for a triangular ``t`` (..., n, n) and ``b`` (..., n, k): forward
    substitution when ``lower``, back substitution otherwise, row by row."""
    n = t.shape[-1]
    order = range(n) if lower else range(n - 1, -1, -1)
    x: dict[int, jnp.ndarray] = {}
    for i in order:
        r = b[..., i, :]
        for j, xj in x.items():
            r = r - t[..., i, j:j + 1] * xj
        x[i] = r if unit_diagonal else r / t[..., i, i:i + 1]
    return jnp.stack([x[i] for i in range(n)], axis=-2)


def triangular_solve_unrolled(a, b, *, left_side: bool, lower: bool, transpose_a: bool,
                              conjugate_a: bool, unit_diagonal: bool):
    """``jax.lax.linalg.triangular_solve`` for real matrices, in array ops: x with
    op(a) x = b (``left_side``) or x op(a) = b, op(a) = a^T when ``transpose_a``; only
    ``a``'s triangle named by ``lower`` is read. ``conjugate_a`` is a no-op for reals."""
    del conjugate_a
    t = jnp.swapaxes(a, -1, -2) if transpose_a else a
    tri_lower = lower != transpose_a  # op(a)'s nonzero triangle
    t = jnp.tril(t) if tri_lower else jnp.triu(t)
    if left_side:
        return _substitute(t, b, tri_lower, unit_diagonal)
    # x t = b  <=>  t^T x^T = b^T
    xt = _substitute(jnp.swapaxes(t, -1, -2), jnp.swapaxes(b, -1, -2), not tri_lower,
                     unit_diagonal)
    return jnp.swapaxes(xt, -1, -2)


def _small_real(aval) -> bool:
    return aval.shape[-1] <= MAX_UNROLLED and jnp.issubdtype(aval.dtype, jnp.floating)


def install() -> None:
    """Register the lowerings (module docstring) on the CPU and CUDA platforms;
    idempotent. Each falls back to the library's rule for a large or complex matrix
    and, except the CPU's Cholesky, in the ``library`` mode."""
    global _installed
    if _installed:
        return
    import functools

    from jax._src.interpreters import mlir
    from jax._src.lax import linalg

    chol = mlir.lower_fun(cholesky_unrolled, multiple_results=False)
    libraries = {
        "cpu": (linalg._cholesky_cpu_lowering, linalg._triangular_solve_cpu_lower),
        "cuda": (functools.partial(linalg._cholesky_gpu_lowering, target_name_prefix="cu"),
                 linalg._triangular_solve_lowering),
    }
    for platform, (chol_lib, solve_lib) in libraries.items():
        always = platform == "cpu"

        def cholesky(ctx, operand, *, _lib=chol_lib, _always=always):
            (aval,) = ctx.avals_in
            if _small_real(aval) and (_always or mode() == "unrolled"):
                return chol(ctx, operand)
            return _lib(ctx, operand)

        def solve(ctx, a, b, *, _lib=solve_lib, **params):
            if _small_real(ctx.avals_in[0]) and mode() == "unrolled":
                rule = mlir.lower_fun(functools.partial(triangular_solve_unrolled, **params),
                                      multiple_results=False)
                return rule(ctx, a, b)
            return _lib(ctx, a, b, **params)

        mlir.register_lowering(linalg.cholesky_p, cholesky, platform=platform)
        mlir.register_lowering(linalg.triangular_solve_p, solve, platform=platform)
    _installed = True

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
- **GPU (by default, ``auto``):** with the libraries, each factorisation is cuSOLVER's
  batched ``potrf`` and each solve cuBLAS's batched ``trsm``, every one with its own
  pointer-array kernels and operand copies: one H200 profile of a 512-env training
  iteration counted 32 ``potrf``, 64 ``trsm`` and 128 ``MakeBatchPointers`` kernels
  (~460 us of its ~4,570 us of device work, `experiments/results/gpu_h200/
  profiles_5df917f/iteration_profile.md`). Unrolled they fuse with their neighbours;
  bench section 4's chunk then ran in 0.75 x / 0.64 x the time (two processes each, one
  H200, `experiments/results/gpu_h200/linalg_de45418/`), its device work 0.94 x.

:data:`ENV` (``HLMC_LINALG``) picks, per process: ``auto`` (the default) is ``unrolled``
on a GPU and ``library`` on the CPU (``xla_options.LINALG_AUTO``); ``library`` keeps
the libraries on a GPU and unrolls only the CPU's Cholesky; ``unrolled`` unrolls the
Cholesky and the triangular solves on every platform, a column (a row of the solution)
at a time, as vector ops; ``unrolled_entries`` the same entry by entry, each entry of the
factor and the solution an array over the batch of its own, so that every op is
elementwise over the batch (on the H200 its fusions took 1.66 x the library's device
time: measured, not used). ``experiments/compile_options.py`` measures the modes. The
value is read when a program is lowered; ``xla_options.checked()`` validates it up front
(a bad value is one line). The factors and solutions equal the libraries' to float32
rounding (tests/test_small_linalg.py).
It is installed when :mod:`hybrid_lmc_jax.robot.model` (the one module that holds MJX)
is imported, so every program of the package that steps MJX uses it.
"""

from __future__ import annotations

import jax.numpy as jnp

# the setting is parsed with the other compile settings (HLMC_XLA_OPTIONS, ...)
from hybrid_lmc_jax.xla_options import LINALG_ENV as ENV  # noqa: F401
from hybrid_lmc_jax.xla_options import LINALG_MODES as MODES  # noqa: F401
from hybrid_lmc_jax.xla_options import linalg_effective as effective_mode

MAX_UNROLLED = 32  # rows; MJX's SATYRR matrices are nv x nv with nv = 10

_installed = False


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


def cholesky_entries(a):
    """:func:`cholesky_unrolled` entry by entry: every entry of the factor a [batch] array
    of its own, so that every op is elementwise over the leading axes."""
    n = a.shape[-1]
    A = [[a[..., i, j] for j in range(n)] for i in range(n)]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j][j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        d = jnp.sqrt(s)
        L[j][j] = d
        for i in range(j + 1, n):
            r = A[i][j]
            for k in range(j):
                r = r - L[i][k] * L[j][k]
            L[i][j] = r / d
    zero = jnp.zeros_like(A[0][0])
    return jnp.stack([jnp.stack([L[i][j] if j <= i else zero for j in range(n)], -1)
                      for i in range(n)], -2)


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
                              conjugate_a: bool, unit_diagonal: bool, entries: bool = False):
    """``jax.lax.linalg.triangular_solve`` for real matrices, in array ops: x with
    op(a) x = b (``left_side``) or x op(a) = b, op(a) = a^T when ``transpose_a``; only
    ``a``'s triangle named by ``lower`` is read. ``conjugate_a`` is a no-op for reals.
    ``entries``: substitute entry by entry (:func:`_substitute_entries`), not row by row."""
    del conjugate_a
    t = jnp.swapaxes(a, -1, -2) if transpose_a else a
    tri_lower = lower != transpose_a  # op(a)'s nonzero triangle
    t = jnp.tril(t) if tri_lower else jnp.triu(t)
    sub = _substitute_entries if entries else _substitute
    if left_side:
        return sub(t, b, tri_lower, unit_diagonal)
    # x t = b  <=>  t^T x^T = b^T
    xt = sub(jnp.swapaxes(t, -1, -2), jnp.swapaxes(b, -1, -2), not tri_lower, unit_diagonal)
    return jnp.swapaxes(xt, -1, -2)


def _substitute_entries(t, b, lower: bool, unit_diagonal: bool):
    """:func:`_substitute` entry by entry: every op elementwise over the leading axes."""
    n, k = t.shape[-1], b.shape[-1]
    order = range(n) if lower else range(n - 1, -1, -1)
    x: dict[int, list] = {}
    for i in order:
        row = []
        for c in range(k):
            r = b[..., i, c]
            for j, xj in x.items():
                r = r - t[..., i, j] * xj[c]
            row.append(r if unit_diagonal else r / t[..., i, i])
        x[i] = row
    return jnp.stack([jnp.stack(x[i], -1) for i in range(n)], -2)


def _small_real(aval) -> bool:
    return aval.shape[-1] <= MAX_UNROLLED and jnp.issubdtype(aval.dtype, jnp.floating)


def install() -> None:
    """Register the lowerings (module docstring) on the CPU and CUDA platforms;
    idempotent. Each falls back to the library's rule for a large or complex matrix
    and, except the CPU's Cholesky (by columns), in the ``library`` mode."""
    global _installed
    if _installed:
        return
    import functools

    from jax._src.interpreters import mlir
    from jax._src.lax import linalg

    def lowered(fun, ctx, *args):
        return mlir.lower_fun(fun, multiple_results=False)(ctx, *args)

    libraries = {
        "cpu": (linalg._cholesky_cpu_lowering, linalg._triangular_solve_cpu_lower),
        "cuda": (functools.partial(linalg._cholesky_gpu_lowering, target_name_prefix="cu"),
                 linalg._triangular_solve_lowering),
    }
    for platform, (chol_lib, solve_lib) in libraries.items():
        def cholesky(ctx, operand, *, _lib=chol_lib, _platform=platform):
            m = effective_mode(_platform)
            if not _small_real(ctx.avals_in[0]) or (m == "library" and _platform != "cpu"):
                return _lib(ctx, operand)
            fun = cholesky_entries if m == "unrolled_entries" else cholesky_unrolled
            return lowered(fun, ctx, operand)

        def solve(ctx, a, b, *, _lib=solve_lib, _platform=platform, **params):
            m = effective_mode(_platform)
            if not _small_real(ctx.avals_in[0]) or m == "library":
                return _lib(ctx, a, b, **params)
            fun = functools.partial(triangular_solve_unrolled,
                                    entries=m == "unrolled_entries", **params)
            return lowered(fun, ctx, a, b)

        mlir.register_lowering(linalg.cholesky_p, cholesky, platform=platform)
        mlir.register_lowering(linalg.triangular_solve_p, solve, platform=platform)
    _installed = True

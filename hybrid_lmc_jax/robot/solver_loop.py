"""MJX's constraint-solver loop with its trip count known to XLA: an option, measured.

``mujoco.mjx._src.solver.solve`` runs its Newton (or CG) iterations as a
``jax.lax.while_loop`` whose condition is data-dependent: stop after ``opt.iterations``
iterations, or sooner once the cost's improvement or the gradient falls below
``opt.tolerance``. On a GPU, XLA runs a while loop of unknown trip count by copying its
predicate to the host after every trip: one H200 profile of bench section 4's 512-env
env step (five MJX steps) counted 22.8 such copies (``MemcpyD2H``) and the device busy
for 2,177 of its 7,425 us (experiments/results/gpu_h200/env_step_hlo_30062ee/).

``HLMC_SOLVER_LOOP`` (:func:`hybrid_lmc_jax.xla_options.solver_loop_mode`, read when a
program is traced) picks the loop:

- ``while`` (the default): MJX's own.
- ``bounded``: MJX's bounded form, :func:`scan_loop` (``solver._while_loop_scan``, its
  line search's): a ``lax.scan`` of ``opt.iterations`` trips whose body runs the
  iteration under ``lax.cond`` while the condition holds and is the identity once it
  fails. The iterates are the same: the condition includes ``solver_niter <
  opt.iterations`` and the body is the identity once it fails. Under ``vmap`` (every
  program of this package) the while loop already evaluates its body on every lane and
  keeps it where that lane's condition holds, which is what the scan's ``cond`` becomes,
  so the trajectories are bitwise MJX's on the CPU (tests/test_solver_loop.py); the
  scan only keeps running (as the identity) once every lane has stopped early.
- ``unrolled``: that scan and the line search's written out as straight-line code
  (``unroll``): the trajectories equal MJX's to float32 rounding, which contacts carry
  on (the same test).

Measured on one H200, one fresh process a mode (experiments/results/gpu_h200/
solver_loop_d694421/): ``bounded`` ran bench section 4's chunk at 0.99 x MJX's loop's
speed; ``unrolled`` at 1.12 x, with 27 % fewer kernels in the env step, but it compiled
the chunk 8.8 s longer (38.9 against 30.1 s), which 10 M env steps in one program repay.
On the 2-core CPU ``unrolled`` compiled 18 s longer
(experiments/results/cpu_reduced/solver_loop_d694421/). So MJX's loop stays the default
(docs/design.md, "MJX's solver loop").

The bound is the model's ``opt.iterations``, read by a wrapper of ``solver.solve`` into a
thread-local (programs are traced in several threads at once: the trainer's
compile-next and the phases); the solver module's ``jax`` name becomes a view of jax
whose ``lax.while_loop`` is the bounded one while a solve is traced (MJX's solver is its
only ``while_loop``). Installed when :mod:`hybrid_lmc_jax.robot.model` (the one module
that holds MJX) is imported, so every MJX step of the package, the bench's two-wheel
reference included, follows the setting.
"""

from __future__ import annotations

import threading
import types

import jax
import jax.numpy as jnp

from hybrid_lmc_jax import xla_options

_bound = threading.local()  # .iterations, .mode: the trip bound and mode of the solve traced
_installed = False


def scan_loop(cond_fun, body_fun, init_val, max_iter: int, unroll: bool = False):
    """A while loop of at most ``max_iter`` trips as a scan whose body runs
    ``body_fun`` under ``lax.cond`` while ``cond_fun`` holds and is the identity once it
    fails: MJX's ``solver._while_loop_scan``, with ``unroll`` written out as straight-line
    code (scan's ``unroll``)."""

    def trip(val):
        val = body_fun(val)
        return val, cond_fun(val)

    def step(carry, _):
        val, go = carry
        return jax.lax.cond(go, trip, lambda v: (v, jnp.zeros((), bool)), val), None

    init = (init_val, jnp.asarray(cond_fun(init_val), bool))
    return jax.lax.scan(step, init, None, length=max_iter, unroll=unroll)[0][0]


def bounded_while_loop(cond_fun, body_fun, init_val):
    """``jax.lax.while_loop`` as a :func:`scan_loop` of the traced solve's
    ``opt.iterations`` trips (unrolled under ``HLMC_SOLVER_LOOP=unrolled``); the plain
    while loop when no solve is being traced."""
    max_iter = getattr(_bound, "iterations", None)
    if max_iter is None:
        return jax.lax.while_loop(cond_fun, body_fun, init_val)
    return scan_loop(cond_fun, body_fun, init_val, max_iter, _bound.mode == "unrolled")


def _line_search_loop(mjx_loop):
    """MJX's line-search loop (``solver._while_loop_scan``), unrolled under
    ``HLMC_SOLVER_LOOP=unrolled``."""

    def loop(cond_fun, body_fun, init_val, max_iter):
        if getattr(_bound, "mode", None) == "unrolled":
            return scan_loop(cond_fun, body_fun, init_val, max_iter, unroll=True)
        return mjx_loop(cond_fun, body_fun, init_val, max_iter)

    return loop


class _Lax(types.ModuleType):
    """The solver module's ``jax.lax``: jax.lax itself but for ``while_loop``."""

    while_loop = staticmethod(bounded_while_loop)

    def __getattr__(self, name):
        return getattr(jax.lax, name)


class _Jax(types.ModuleType):
    """The solver module's ``jax``: jax itself but for ``lax.while_loop``."""

    lax = _Lax("jax.lax")

    def __getattr__(self, name):
        return getattr(jax, name)


def install() -> None:
    """Route MJX's solver loop through ``HLMC_SOLVER_LOOP`` (idempotent; see the module
    doc)."""
    global _installed
    if _installed:
        return
    from mujoco.mjx._src import solver

    unbounded_solve = solver.solve

    def solve(m, d):
        mode = xla_options.solver_loop_mode()
        if mode == "while":
            return unbounded_solve(m, d)
        outer = getattr(_bound, "iterations", None), getattr(_bound, "mode", None)
        _bound.iterations, _bound.mode = int(m.opt.iterations), mode
        try:
            return unbounded_solve(m, d)
        finally:
            _bound.iterations, _bound.mode = outer

    solve.__doc__ = unbounded_solve.__doc__
    solver.jax = _Jax("jax")
    solver._while_loop_scan = _line_search_loop(solver._while_loop_scan)
    solver.solve = solve
    _installed = True


def installed() -> bool:
    return _installed

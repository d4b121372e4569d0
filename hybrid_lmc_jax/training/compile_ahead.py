"""Programs compiled ahead of time, in background threads (:class:`Ahead`), while the
host initializes, trains or waits: the host loop's chunk and evaluation
(``HLMC_COMPILE_AHEAD``, :func:`hybrid_lmc_jax.xla_options.compile_ahead`), the next
training's init and chunk while this one trains (:func:`prefetch`, :func:`take`), and
bench's and the experiments' compile timings (:func:`compile_programs`)."""

from __future__ import annotations

import concurrent.futures as cf
import threading
import time

import jax

from hybrid_lmc_jax.agents.ensemble import stack_members
from hybrid_lmc_jax.training.program import Program, state_spec


def program_args(prog: Program, name: str) -> tuple:
    """The abstract arguments of program ``name``: ``init`` (none), ``chunk``,
    ``evaluate`` or ``finish`` (the state)."""
    if name == "init":
        return ()
    if name in ("chunk", "evaluate", "finish"):
        return (state_spec(prog),)
    raise ValueError(f"no program {name!r}")


def compile_programs(prog: Program, names: tuple[str, ...], concurrent: bool = True
                     ) -> dict[str, tuple[object, float]]:
    """{name: (compiled, seconds from its trace to its executable)} for the Program's
    ``names``, compiled ahead of time: with ``concurrent`` all at once, each in its own
    thread (:class:`Ahead`), else one after the other."""
    ahead = {}
    for name in names:
        ahead[name] = Ahead(getattr(prog, name), program_args(prog, name), name)
        if not concurrent:
            ahead[name].settle()
    return {name: (a.result(), a.seconds) for name, a in ahead.items()}


def _spec(tree):
    """The arrays' shapes, dtypes and shardings: what lowering needs, not their data."""
    return jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), tree)


class Ahead:
    """A jitted program traced and compiled in a background thread; calling it waits for
    the compile, then runs the compiled program. XLA releases Python's lock while it
    compiles, so other programs compile meanwhile, and the device runs chunks while the
    host waits for them (on a 16-core H200 host, init + chunk + evaluate compiled
    together took 35.5 s against 54.9 s one after the other, gpu_h200/compile_options.md).
    A training that stops before it needs the program waits for the compile
    (:meth:`settle`) rather than exit while XLA compiles: a compile on the main thread
    held a Ctrl-C until it finished too."""

    def __init__(self, jitted, args: tuple, name: str):
        self._future: cf.Future = cf.Future()
        self.seconds = 0.0  # from the start of its trace to its executable
        if not hasattr(jitted, "lower"):  # not jitted (a wrapped program): run as it is
            self._future.set_result(jitted)
            return
        t = time.perf_counter()

        def work():
            try:
                compiled = jitted.lower(*args).compile()
                self.seconds = time.perf_counter() - t
                self._future.set_result(compiled)
            except BaseException as e:  # raised where the program is called
                self._future.set_exception(e)

        threading.Thread(target=work, name=f"hlmc-compile-{name}", daemon=True).start()

    @classmethod
    def evaluation(cls, prog: Program, ts, size: int = 1) -> Ahead:
        """``evaluate``, or ``evaluate_many`` of ``size`` actors stacked as
        :class:`PendingEvals` stacks them, or with the evaluation lanes ``finish`` (what
        ends them), for states like ``ts``."""
        if prog.finish is not None:
            return cls(prog.finish, (_spec(ts),), "finish")
        if size == 1:
            return cls(prog.evaluate, (_spec(ts),), "evaluate")
        actors = _spec(stack_members([ts.agent.actor_params] * size))
        return cls(prog.evaluate_many, (_spec(ts), actors), "evaluate_many")

    def result(self):
        """The compiled program (waits for its compile; raises what the compile raised)."""
        return self._future.result()

    def __call__(self, *args):
        return self.result()(*args)

    def settle(self) -> None:
        """Wait for the compile to end, whatever its outcome (a Ctrl-C included)."""
        while True:
            try:
                cf.wait([self._future])
                return
            except KeyboardInterrupt:
                continue


# Programs of a training still to come, compiling now (prefetch) until its loop takes
# them (take): keyed by the jitted function, which the program cache (build_program)
# hands to both; the function is kept beside its Ahead, so its id stays its own.
_PREFETCHED: dict[int, tuple[object, Ahead]] = {}
_PREFETCH_LOCK = threading.Lock()


def prefetch(prog: Program, names: tuple[str, ...] = ("init", "chunk")) -> None:
    """Start compiling ``prog``'s ``names`` now, each in its own thread, for a training
    of the same program started later (Table II's next group while this one trains):
    its loop takes them (:func:`take`) instead of compiling them again."""
    for name in names:
        fn = getattr(prog, name)
        with _PREFETCH_LOCK:
            if id(fn) not in _PREFETCHED:
                _PREFETCHED[id(fn)] = (fn, Ahead(fn, program_args(prog, name), name))


def take(prog: Program, name: str) -> Ahead | None:
    """The compile :func:`prefetch` started of ``prog``'s ``name`` (removed from the
    prefetched ones), or None."""
    fn = getattr(prog, name)
    with _PREFETCH_LOCK:
        got = _PREFETCHED.pop(id(fn), None)
    return got[1] if got is not None and got[0] is fn else None

"""XLA compiler options of the trainer's programs (init, chunk, evaluate, keep).

They are set per program (``jax.jit(..., compiler_options=...)``), not process-wide
through ``XLA_FLAGS``, so another library's programs in the same process (brax's SAC in
``hlmc bench`` section 4) keep XLA's defaults. The environment variable
``HLMC_XLA_OPTIONS`` overrides :data:`DEFAULTS` for one process, written like
``XLA_FLAGS``: ``"--xla_gpu_autotune_level=0 --xla_gpu_enable_command_buffer="``;
``"none"`` drops every default. ``experiments/compile_options.py`` measures the
candidates (compile seconds and seconds per chunk) on the device it runs on.
``HLMC_LINALG`` (:func:`linalg_mode`) picks how MJX's small factorisations and solves
lower (``hybrid_lmc_jax/robot/small_linalg.py``) and ``HLMC_SOLVER_LOOP``
(:func:`solver_loop_mode`) how MJX's solver loop does
(``hybrid_lmc_jax/robot/solver_loop.py``); they are parsed and recorded here with the
other settings.
"""
from __future__ import annotations

import os

ENV = "HLMC_XLA_OPTIONS"

# Options applied to every trainer program unless HLMC_XLA_OPTIONS replaces them. Empty:
# XLA's defaults (see experiments/results/*/compile_options.md for what was measured).
DEFAULTS: dict[str, str | bool] = {}


def parse(text: str) -> dict[str, str | bool]:
    """``"--xla_a=1 --xla_b=x,y --xla_c=false"`` -> ``{"xla_a": "1", "xla_b": "x,y",
    "xla_c": False}`` (XLA parses the strings; booleans must be Python bools);
    ``"none"`` -> {}. A ValueError names the first malformed item."""
    text = text.strip()
    if text.lower() == "none":
        return {}
    out = {}
    for item in text.split():
        name, eq, value = item.removeprefix("--").partition("=")
        if not eq or not name.startswith("xla_") or not name.replace("_", "").isalnum():
            raise ValueError(f"{ENV}: {item!r} is not --xla_<name>=<value>")
        out[name] = {"true": True, "false": False}.get(value.lower(), value)
    return out


def compiler_options() -> dict[str, str | bool] | None:
    """The options for a trainer program: HLMC_XLA_OPTIONS when set, else DEFAULTS;
    None when there are none (jax.jit's default)."""
    text = os.environ.get(ENV)
    opts = dict(DEFAULTS) if text is None else parse(text)
    return opts or None


def checked() -> dict[str, str | bool] | None:
    """:func:`compiler_options`, validated by XLA on a one-op program: a ValueError names
    an unknown option or a bad value (or a bad ``HLMC_LINALG``,
    :mod:`hybrid_lmc_jax.robot.small_linalg`, or ``HLMC_SOLVER_LOOP``,
    :mod:`hybrid_lmc_jax.robot.solver_loop`) before any real program is traced."""
    import jax
    import jax.numpy as jnp

    linalg_mode()  # HLMC_LINALG and HLMC_SOLVER_LOOP, the other settings of how
    solver_loop_mode()  # programs lower
    opts = compiler_options()
    if opts:
        try:
            jax.jit(lambda x: x + 1, compiler_options=opts).lower(jnp.zeros(())).compile()
        except Exception as e:  # XLA raises JaxRuntimeError INVALID_ARGUMENT
            raise ValueError(f"{ENV}: {str(e).splitlines()[0]}") from None
    return opts


def describe() -> str:
    """One line for logs and results files (with ``HLMC_COMPILE_AHEAD=0`` when set,
    ``HLMC_LINALG=<mode>`` when the mode in effect on the default backend is not
    ``library``: on a GPU ``HLMC_LINALG=unrolled`` unless set otherwise, and
    ``HLMC_CHUNK`` / ``HLMC_SOLVER_LOOP`` when not their defaults)."""
    opts = compiler_options()
    src = ENV if os.environ.get(ENV) is not None else "defaults"
    text = f"XLA defaults ({src})" if not opts else " ".join(
        f"--{k}={str(v).lower() if isinstance(v, bool) else v}"
        for k, v in opts.items()) + f" ({src})"
    ahead = os.environ.get(AHEAD_ENV, "1").strip()
    text = text if ahead == "1" else f"{text}; {AHEAD_ENV}={ahead}"
    try:
        linalg = linalg_effective(_backend())
    except ValueError:  # a bad HLMC_LINALG: recorded as given (checked() refuses it)
        linalg = _linalg_text()
    text = text if linalg == "library" else f"{text}; {LINALG_ENV}={linalg}"
    chunk = os.environ.get(CHUNK_ENV, "scan").strip().lower()
    text = text if chunk == "scan" else f"{text}; {CHUNK_ENV}={chunk}"
    loop = os.environ.get(SOLVER_LOOP_ENV, "while").strip().lower()
    return text if loop == "while" else f"{text}; {SOLVER_LOOP_ENV}={loop}"


AHEAD_ENV = "HLMC_COMPILE_AHEAD"


def compile_ahead() -> bool:
    """Whether ``loop.train_loop`` compiles its chunk and evaluation in background
    threads (``HLMC_COMPILE_AHEAD``: ``1``, the default, or ``0`` to compile each program
    on the main thread when it is first called, as before; for measuring the one against
    the other). A ValueError names any other value."""
    text = os.environ.get(AHEAD_ENV, "1").strip()
    if text not in ("0", "1"):
        raise ValueError(f"{AHEAD_ENV}: {text!r} is not 0 or 1")
    return text == "1"


LINALG_ENV = "HLMC_LINALG"
LINALG_MODES = ("auto", "library", "unrolled", "unrolled_entries")
# what ``auto`` (HLMC_LINALG unset) means per platform: on a GPU the unrolled array ops ran
# section 4's chunk in 0.75 x / 0.64 x the time of cuSOLVER's and cuBLAS's calls (one
# H200, experiments/results/gpu_h200/linalg_de45418/); on the CPU the unrolled solves
# compiled slower and make train's first two chunks took 1.05-1.08 x the wall clock with
# them (experiments/results/cpu_reduced/linalg_ab_7ff20fc/), so it keeps LAPACK's solves
LINALG_AUTO = {"cpu": "library", "gpu": "unrolled"}


def _linalg_text() -> str:
    return os.environ.get(LINALG_ENV, "auto").strip().lower()


def linalg_mode() -> str:
    """How MJX's small factorisations and triangular solves lower
    (``HLMC_LINALG``, :mod:`hybrid_lmc_jax.robot.small_linalg`): ``auto`` when unset;
    a ValueError for a value not in :data:`LINALG_MODES`."""
    m = _linalg_text()
    if m not in LINALG_MODES:
        raise ValueError(f"{LINALG_ENV} must be one of {', '.join(LINALG_MODES)}, got {m!r}")
    return m


def linalg_effective(platform: str) -> str:
    """The mode that lowers on ``platform`` (``cpu``, or ``gpu`` / ``cuda``):
    :func:`linalg_mode`, with ``auto`` resolved by :data:`LINALG_AUTO`."""
    m = linalg_mode()
    if m != "auto":
        return m
    return LINALG_AUTO["cpu" if platform == "cpu" else "gpu"]


def _backend() -> str:
    import jax

    return jax.default_backend()


CHUNK_ENV = "HLMC_CHUNK"
CHUNK_MODES = ("scan", "phases")


def chunk_mode() -> str:
    """How a timed training runs its chunks (``HLMC_CHUNK``): ``scan`` (the default) as
    the one program ``Program.chunk``, ``phases`` as its collection and update, two
    programs an iteration (:mod:`hybrid_lmc_jax.training.phases`; bench section 3's
    and 4's clock, ``bench.time_to_target.train_curve``). A ValueError names any other
    value."""
    m = os.environ.get(CHUNK_ENV, "scan").strip().lower()
    if m not in CHUNK_MODES:
        raise ValueError(f"{CHUNK_ENV} must be one of {', '.join(CHUNK_MODES)}, got {m!r}")
    return m


SOLVER_LOOP_ENV = "HLMC_SOLVER_LOOP"
SOLVER_LOOP_MODES = ("while", "bounded", "unrolled")


def solver_loop_mode() -> str:
    """How MJX's constraint-solver loop lowers (``HLMC_SOLVER_LOOP``,
    :mod:`hybrid_lmc_jax.robot.solver_loop`): ``while`` (the default) MJX's own
    data-dependent while loop, ``bounded`` a scan of ``opt.iterations`` trips,
    ``unrolled`` that scan and the line search's written out as straight-line code
    (both for measuring). A ValueError names any other value."""
    m = os.environ.get(SOLVER_LOOP_ENV, "while").strip().lower()
    if m not in SOLVER_LOOP_MODES:
        raise ValueError(f"{SOLVER_LOOP_ENV} must be one of {', '.join(SOLVER_LOOP_MODES)}, "
                         f"got {m!r}")
    return m

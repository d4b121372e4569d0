"""Test-session settings: CPU, and cheaper XLA compilation.

Compilation dominates this suite's time on a 2-core CPU (an MJX step takes seconds to
compile, the programs run for milliseconds), so the CPU backend compiles cheaply (no
fusion emitters, no expensive LLVM passes, optimization level 0: the trainer's chunk
compiles in 17 s instead of 31 s): results agree to float rounding, and nothing here
measures speed.
"""

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Two more that only change how XLA compiles, not what the program computes: one LLVM
# module (no split into parallel codegen parts, which on 2 busy cores only adds work) and
# the plain scheduler (the concurrency-optimized one costs compile time for thunk
# concurrency that these millisecond programs do not need): ~13 % less CPU time to
# compile the trainer's evaluate and chunk here.
_FAST_COMPILE = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false",
                 "--xla_llvm_disable_expensive_passes=true",
                 "--xla_cpu_parallel_codegen_split_count=1",
                 "--xla_cpu_enable_concurrency_optimized_scheduler=false")
_flags = os.environ.get("XLA_FLAGS", "")
for _f in _FAST_COMPILE:
    if _f.split("=")[0] not in _flags:
        _flags += " " + _f
os.environ["XLA_FLAGS"] = _flags.strip()
os.environ.setdefault("MPLBACKEND", "Agg")
# JAX's persistent compilation cache, shared by both xdist workers and the subprocesses
# tests start: a program compiled again with the same HLO, flags and versions (the
# experiment scripts' second invocations, bench's second run, the same env step in
# several modules) is loaded instead of compiled; the cache key covers everything that
# changes the executable, so a stale entry is never used. Tracing is not cached: the
# tests that count traces still see every trace.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      os.path.join(tempfile.gettempdir(), "hlmc-tests-jax-cache"))


import gc  # noqa: E402
import sys  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop every compiled program after each test module: a whole-suite process would
    otherwise keep hundreds of MJX executables alive (gigabytes on a 24 GiB machine)."""
    yield
    import jax

    from hybrid_lmc_jax.evaluation import evaluate
    from hybrid_lmc_jax.training import program

    program._build_program.cache_clear()
    evaluate._RUNS.clear()
    common = sys.modules.get("common")  # experiments/common.py, when a test imported it
    if common is not None and hasattr(common, "_eval_fn"):
        common._eval_fn.cache_clear()
    jax.clear_caches()
    gc.collect()


# the modules by their time on a 2-core CPU (CI's, longest first: minutes down to ~20 s),
# started in this order: under CI's `-n 2 --dist loadfile` a module is one unit of work,
# and a long one started last is the suite's tail while the other worker sits idle; the
# short modules after these fill the end
_LONGEST_FIRST = ("test_trainer.py", "test_bench.py", "test_table2.py", "test_experiments.py",
                  "test_multidevice.py", "test_env.py", "test_eval_lanes.py", "test_cli.py",
                  "test_robot.py", "test_residual_headroom.py", "test_physics_options.py",
                  "test_eval.py", "test_learner_options.py", "test_execution_rules.py",
                  "test_render.py", "test_agents.py", "test_learning_dynamics.py",
                  "test_sweep.py", "test_obs_norm.py", "test_deploy.py")


def pytest_configure(config):
    """Keep this file's module order under ``--dist loadfile``: pytest-xdist otherwise
    reorders the modules by their number of tests (``--loadscope-reorder``, its default),
    which put the one-test multidevice module (minutes) last: a tail of ~2 minutes with
    the other worker idle."""
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: file order kept

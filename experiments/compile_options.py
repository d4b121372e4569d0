"""What XLA compiler options do to the trainer's compile time and its time per chunk.

Bench section 4 on the satyrr plant (H200, commit 1a93ed2) spent 27.0 of ours' 53.3 s
to brax's return compiling, and at parity per env step that start is goal 4's lever; the
iteration profile counted ~4,300 kernels per 512-env training iteration (device-bound
untraced: 5.7 of its 7.1 ms busy, results/gpu_h200/iteration_profile_1a93ed2/). Options
of two kinds address these: less work at compile
time (``xla_gpu_autotune_level``, ``xla_gpu_enable_triton_gemm``, LLVM at a lower
optimization level, ``xla_backend_optimization_level``), and CUDA-graph command
buffers that also capture while loops and conditionals (MJX's solver and line-search
loops), which cut the launches. ``linalg_library``, ``linalg_unrolled`` and
``linalg_unrolled_entries`` are not XLA options: they set ``HLMC_LINALG`` (MJX's small
Cholesky factorisations and triangular solves as cuSOLVER / cuBLAS calls, or as array ops
by columns or entry by entry, hybrid_lmc_jax/robot/small_linalg.py; ``default`` leaves it
unset: by columns on a GPU). This script builds bench section 4's program
(``loop.build_program``, the fast preset, ``sac`` by default) once per variant, each in a
fresh process with ``HLMC_XLA_OPTIONS`` set (XLA's in-process autotuning cache would
otherwise carry over), and reports per variant: the compile seconds of init, evaluate
and chunk, the first chunk call, the median of ``--chunks`` further chunk calls, env
steps/s, an evaluation's seconds, and the chunk's mean reward (a gross check only: a GPU
run is not bitwise repeatable, and the same variant's reward spread 0.77-0.97 over five
processes on one H200, results/gpu_h200/compile_options_c4534f0/ and linalg_de45418/).
The files are rewritten after each variant; a variant whose process fails is recorded
with its error's last line.

    python experiments/compile_options.py                     # every variant (GPU)
    python experiments/compile_options.py --variants default,autotune0
    python experiments/compile_options.py --quick             # a CPU smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common as C  # noqa: E402
from update_profile import write_profile  # noqa: E402

from hybrid_lmc_jax import bench, xla_options  # noqa: E402
from hybrid_lmc_jax.fileio import clean_json  # noqa: E402
from hybrid_lmc_jax.methods import TRAINED_METHODS  # noqa: E402
from hybrid_lmc_jax.provenance import device_info, environment_record  # noqa: E402

CMDBUF_WHILE = ("--xla_gpu_enable_command_buffer="
                "FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL")
VARIANTS: dict[str, str] = {
    "default": "none",
    "autotune0": "--xla_gpu_autotune_level=0",
    "llvm_o1": "--xla_backend_optimization_level=1",
    "cmdbuf_while": CMDBUF_WHILE,
    "no_triton_gemm": "--xla_gpu_enable_triton_gemm=false",
    # the compile's LLVM / ptxas work over 16 threads (the GPU hosts have 16 cores)
    "compile_parallel16": "--xla_gpu_force_compilation_parallelism=16",
    "autotune0+cmdbuf_while": "--xla_gpu_autotune_level=0 " + CMDBUF_WHILE,
    "concurrent": "none",
    "cmdbuf_while+concurrent": CMDBUF_WHILE,
    "linalg_library": "none",
    "linalg_unrolled": "none",
    "linalg_unrolled_entries": "none",
    "solver_bounded": "none",
    "solver_unrolled": "none",
}
# variants that set another of the package's environment variables in their process:
# how MJX's small Cholesky factorisations and triangular solves lower
# (HLMC_LINALG, hybrid_lmc_jax/robot/small_linalg.py) and MJX's solver loop
# (HLMC_SOLVER_LOOP, hybrid_lmc_jax/robot/solver_loop.py)
EXTRA_ENV: dict[str, dict[str, str]] = {
    "linalg_library": {xla_options.LINALG_ENV: "library"},
    "linalg_unrolled": {xla_options.LINALG_ENV: "unrolled"},
    "linalg_unrolled_entries": {xla_options.LINALG_ENV: "unrolled_entries"},
    # MJX's solver loop as a scan of opt.iterations trips (robot/solver_loop.py)
    "solver_bounded": {xla_options.SOLVER_LOOP_ENV: "bounded"},
    # the solver's and the line search's loops written out as straight-line code
    "solver_unrolled": {xla_options.SOLVER_LOOP_ENV: "unrolled"}}
# variants whose init, evaluate and chunk compile concurrently (loop.compile_programs):
# each program traced and compiled in its own thread
CONCURRENT = {"concurrent", "cmdbuf_while+concurrent"}
# Measured and dropped: the LLVM module split over several threads
# (--xla_gpu_enable_llvm_module_compilation_parallelism) is not an option of jax 0.11.2's
# XLA on the GPU (results/gpu_h200/compile_options_c4534f0/).


def measure(method: str, quick: bool, chunks: int, concurrent: bool = False) -> dict:
    """In this process (HLMC_XLA_OPTIONS already set): compile and time one program.
    ``compile_s`` is the wall clock from the first trace to the last executable that
    section 4's clock waits for (init and chunk; with ``concurrent`` the evaluation's
    compile overlaps them)."""
    import jax
    import numpy as np

    from hybrid_lmc_jax.training import loop

    plan = bench.make_plan(bench.BenchOptions(quick=quick))
    cfg = bench.train_config(plan, method)
    prog = loop.build_program(cfg, loop.make_runs(cfg))
    t = time.perf_counter()
    progs = loop.compile_programs(prog, ("init", "chunk", "evaluate"), concurrent)
    wall = time.perf_counter() - t
    (init_c, c_init), (chunk_c, c_chunk), (eval_c, c_eval) = (
        progs[k] for k in ("init", "chunk", "evaluate"))
    ts = bench.block_ready(init_c())
    first, times, (ts_out, m) = bench.timed(bench.threaded(chunk_c, ts), chunks)
    e_first, e_times, _ = bench.timed(lambda: eval_c(ts_out), 2)
    steps = cfg.num_envs * cfg.collect_steps * cfg.iters_per_chunk
    med = bench.median_of(times)
    return {"status": "ok", "options": xla_options.describe(),
            "compile_init_s": c_init, "compile_eval_s": c_eval, "compile_chunk_s": c_chunk,
            "compile_s": wall if concurrent else c_init + c_chunk,
            "compile_all_s": wall, "concurrent": concurrent, "first_chunk_s": first,
            "chunk_times_s": times,
            "chunk_median_s": med, "env_steps_per_chunk": steps,
            "env_steps_per_s": steps / med, "eval_median_s": bench.median_of(e_times),
            "chunk_mean_reward": float(np.mean(jax.device_get(m["reward"]))),
            "config": bench.config_record(cfg)}


def run_variant(name: str, method: str, quick: bool, chunks: int) -> dict:
    """One fresh process for one variant; its record (or its error's last line)."""
    env = dict(os.environ, **{xla_options.ENV: VARIANTS[name]}, **EXTRA_ENV.get(name, {}))
    # real compiles: a persistent compilation cache (gpu_session.sh sets one for its
    # other stages) would hand a later variant with the same programs the earlier's
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    cmd = [sys.executable, os.path.abspath(__file__), "--child", "--method", method,
           "--chunks", str(chunks)] + (["--quick"] if quick else []) + (
        ["--concurrent"] if name in CONCURRENT else [])
    parts = [] if VARIANTS[name] == "none" else [VARIANTS[name]]
    parts += [f"{k}={v}" for k, v in EXTRA_ENV.get(name, {}).items()]
    return C.child_record(cmd, env, variant=name, flags=" ".join(parts) or "none")


def _f(x, fmt=".1f"):
    return "n/a" if x is None else format(x, fmt)


def summarize(rows: list[dict]) -> list[dict]:
    """Per variant, over its processes (repeats): the median of each figure and the
    range of the compile seconds; failed processes counted apart."""
    out = []
    for v in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == v]
        ok = [r for r in mine if r["status"] == "ok"]
        s = {"variant": v, "flags": mine[0]["flags"], "processes": len(mine),
             "failed": len(mine) - len(ok),
             "error": next((r["error"] for r in mine if r["status"] != "ok"), None)}
        if ok:
            for k in ("compile_init_s", "compile_eval_s", "compile_chunk_s", "compile_s",
                      "compile_all_s", "first_chunk_s", "chunk_median_s", "env_steps_per_s",
                      "eval_median_s", "chunk_mean_reward"):
                have = [r[k] for r in ok if k in r]  # rows of older files lack some
                s[k] = bench.median_of(have) if have else None
            s["compile_range_s"] = (min(r["compile_s"] for r in ok),
                                    max(r["compile_s"] for r in ok))
        out.append(s)
    return out


def report(rows: list[dict], env: dict, params: dict) -> str:
    summ = summarize(rows)
    base = next((r for r in summ if r["variant"] == "default" and "compile_s" in r), None)
    lines = ["# XLA compiler options: compile time and time per chunk\n",
             f"- device: {env['card']} ({env['platform']}); commit {env['git_commit'][:7]}; "
             f"{env['date']}; jax {env['versions'].get('jax')}",
             f"- program: bench section 4's `{params['method']}` config (loop.build_program),"
             f" {params['chunks']} timed chunk calls after the first; one fresh process per "
             f"variant and repeat ({params.get('repeats', 1)} a variant, run in turn), the "
             "medians over them; compile = init + chunk (what section 4's clock counts; "
             "evaluate's compile is left out of it), or for the `concurrent` variants "
             "(`loop.compile_programs`: each program traced and compiled in its own "
             "thread) the wall clock until all three are compiled; all three "
             "= the wall clock of init, chunk and evaluate's compiles\n",
             "| variant | compile init / eval / chunk (s) | compile (s) [range] | all three (s) | "
             "first chunk (s) | chunk (s) | env steps/s | vs default | eval (s) | "
             "chunk mean reward |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in summ:
        if "compile_s" not in r:
            lines.append(f"| {r['variant']} | error: {r['error']} | | | | | | | | |")
            continue
        vs = "" if base is None else f"{base['chunk_median_s'] / r['chunk_median_s']:.2f} x"
        lo, hi = r["compile_range_s"]
        rng = f" [{lo:.1f}-{hi:.1f}]" if r["processes"] - r["failed"] > 1 else ""
        fail = f" ({r['failed']} of {r['processes']} failed)" if r["failed"] else ""
        lines.append(
            f"| {r['variant']}{fail} | {_f(r['compile_init_s'])} / {_f(r['compile_eval_s'])}"
            f" / {_f(r['compile_chunk_s'])} | {_f(r['compile_s'])}{rng} | "
            f"{_f(r.get('compile_all_s'))} | "
            f"{_f(r['first_chunk_s'], '.2f')} | {_f(r['chunk_median_s'], '.3f')} | "
            f"{r['env_steps_per_s']:,.0f} | {vs} | {_f(r['eval_median_s'], '.2f')} | "
            f"{r['chunk_mean_reward']:.6f} |")
    lines += ["", "Flags:", ""] + [f"- {r['variant']}: `{r['flags']}`" for r in summ]
    return "\n".join(lines) + "\n"


def _variants(text: str) -> list[str]:
    return C.choice_list("--variants", text, VARIANTS)


def _method(text: str) -> str:
    if text not in TRAINED_METHODS:
        raise argparse.ArgumentTypeError(f"--method: {text!r} is not a trained method")
    return text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a small CPU smoke run")
    p.add_argument("--variants", type=_variants, default=list(VARIANTS),
                   help=f"comma-separated, from {', '.join(VARIANTS)} (default: all)")
    p.add_argument("--method", type=_method, default="sac")
    p.add_argument("--chunks", type=C._positive, default=3, help="timed chunk calls")
    p.add_argument("--repeats", type=C._positive, default=1,
                   help="fresh processes per variant, taken in turn (compile times vary "
                        "by seconds between processes)")
    p.add_argument("--out-dir", default=os.path.join(C.ROOT, "experiments", "results"))
    p.add_argument("--work-dir", default=None, help="unused (gpu_session.sh passes it)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--concurrent", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        rec = measure(a.method, a.quick, a.chunks, a.concurrent)
        print(json.dumps(clean_json(rec)), flush=True)
        return 0
    env = environment_record(device_info(), None)
    params = {"method": a.method, "chunks": a.chunks, "quick": a.quick,
              "repeats": a.repeats}
    name = "compile_options_quick" if a.quick else "compile_options"
    rows = []
    for rep, v in ((rep, v) for rep in range(a.repeats) for v in a.variants):
        rows.append(dict(run_variant(v, a.method, a.quick, a.chunks), repeat=rep))
        r = rows[-1]
        print(f"{v} (repeat {rep}): {r['status']}, " + (
            f"compile {r['compile_s']:.1f} s, chunk {r['chunk_median_s']:.3f} s"
            if r["status"] == "ok" else r["error"]), flush=True)
        write_profile(a.out_dir, name, {"environment": env, "params": params, "rows": rows},
                      report(rows, env, params))
    return 0


if __name__ == "__main__":
    sys.exit(main())

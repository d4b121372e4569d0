"""Section 5, ``memory``: peak device memory (``peak_bytes_in_use``) of short training runs
over a small (envs, buffer) grid, each in a fresh process (the peak counter never resets);
on a CPU, the planned bytes of the training state instead, labelled so.

The child processes: ``python -m hybrid_lmc_jax.bench device-info | probe-memory REQUEST``
(:func:`main`) print one ``HLMC-BENCH-RESULT {json}`` line that :func:`child` reads."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import traceback
from typing import Any

import jax

from hybrid_lmc_jax.bench.plan import Plan, plan_from_json, plan_json, train_config
from hybrid_lmc_jax.bench.timing import Budget, block_ready, compile_ahead, err, log
from hybrid_lmc_jax.fileio import clean_json
from hybrid_lmc_jax.provenance import device_info
from hybrid_lmc_jax.training import loop
from hybrid_lmc_jax.training.memory import DoesNotFit, tree_bytes

_RESULT_MARK = "HLMC-BENCH-RESULT "
_FORCE_MEASURE = "HLMC_BENCH_MEASURE_ON_CPU"  # "1": section 5 takes the accelerator path


def _memory_point(plan: Plan, envs: int, buffer: int, measure: bool) -> dict:
    row: dict[str, Any] = {"envs": envs, "buffer": buffer}
    cfg = train_config(plan, "hybrid_lmc", num_envs=envs, buffer_size=buffer, warmup_steps=0,
                       iters_per_chunk=plan.memory_iters)
    runs = loop.make_runs(cfg)
    prog = loop.build_program(cfg, runs, plan.devices)
    shapes = jax.eval_shape(prog.init)
    items = {"replay buffer": tree_bytes(shapes.buffer), "agents": tree_bytes(shapes.agent),
             "env states": tree_bytes(shapes.env_state)}
    items["other state"] = tree_bytes(shapes) - sum(items.values())  # keys, counters
    row.update(planned_bytes=tree_bytes(shapes), planned=items, members=cfg.members or 10,
               status="ok")
    if not measure:
        row.update(peak_bytes=None, kind="planned, not measured")
        return row
    row["kind"] = "measured"
    try:
        row["memory_plan"] = loop.memory_plan(prog)
    except DoesNotFit as e:
        row.update(status="does not fit", error=str(e), peak_bytes=None)
        return row
    # compile both before anything is allocated, so the peak is the run's, not the
    # compiler's scratch on top of the live state
    init_c, _ = compile_ahead(prog.init)
    chunk_c, _ = compile_ahead(prog.chunk, shapes)
    ts = block_ready(init_c())
    try:
        ma = chunk_c.memory_analysis()
        row["compiled_chunk"] = {k: int(getattr(ma, k)) for k in (
            "argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes",
            "alias_size_in_bytes") if hasattr(ma, k)}
    except Exception as e:  # noqa: BLE001 - optional
        row["compiled_chunk"] = {"error": err(e)}
    ts, m = chunk_c(ts)
    block_ready((ts, m))
    stats = jax.devices()[0].memory_stats() or {}
    row["peak_bytes"] = stats.get("peak_bytes_in_use")
    row["bytes_in_use_after"] = stats.get("bytes_in_use")
    row["bytes_limit"] = stats.get("bytes_limit")
    return row


def _probe_memory(request: dict) -> dict:
    """Child side of section 5: on a CPU every grid point planned; on an accelerator the
    first point measured (one per process: the peak counter never resets)."""
    info = device_info()
    plan = plan_from_json(request["plan"])
    measure = info["platform"] != "cpu" or os.environ.get(_FORCE_MEASURE) == "1"
    points = [tuple(p) for p in request["points"]]
    rows = []
    for envs, buf in (points[:1] if measure else points):
        try:
            rows.append(_memory_point(plan, int(envs), int(buf), measure))
        except Exception as e:  # noqa: BLE001
            rows.append({"envs": envs, "buffer": buf, "status": "error", "error": err(e),
                         "traceback": traceback.format_exc()[-2000:]})
    return {**info, "rows": rows}


def child(args: list[str], timeout: float) -> dict:
    """The result a child ``python -m hybrid_lmc_jax.bench ARGS`` printed (its stderr is
    this process's); a RuntimeError when it printed none."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.run([sys.executable, "-m", "hybrid_lmc_jax.bench", *args],
                          stdout=subprocess.PIPE, stderr=None, text=True, env=env,
                          timeout=max(1.0, timeout))
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(_RESULT_MARK):
            return json.loads(line[len(_RESULT_MARK):])
    tail = proc.stdout.strip().splitlines()[-1:] or [""]
    raise RuntimeError(f"child process exited with status {proc.returncode} without a "
                       f"result ({tail[0][:200]})")


def section_memory(plan: Plan, budget: Budget) -> dict:
    points = list(plan.memory_grid)
    rows: list[dict] = []
    kind = None
    todo = points
    while todo:
        if budget.left < 5:
            rows += [{"envs": e, "buffer": b, "status": "skipped", "error": "section budget"}
                     for e, b in todo]
            break
        req = {"plan": plan_json(plan), "points": [list(p) for p in todo]}
        try:
            out = child(["probe-memory", json.dumps(req)], timeout=budget.left)
        except subprocess.TimeoutExpired:
            rows.append({"envs": todo[0][0], "buffer": todo[0][1], "status": "skipped",
                         "error": "section budget ran out during this probe"})
            todo = todo[1:]
            continue
        except Exception as e:  # noqa: BLE001
            rows.append({"envs": todo[0][0], "buffer": todo[0][1], "status": "error",
                         "error": err(e)})
            todo = todo[1:]
            continue
        rows += out["rows"]
        kind = next((r["kind"] for r in out["rows"] if r.get("kind")), kind)
        for r in out["rows"]:
            peak = r.get("peak_bytes")
            log(f"5 memory: {r['envs']:,} envs, buffer {r['buffer']:,}: "
                f"{r.get('status')}, planned {r.get('planned_bytes')} B, peak {peak}")
        todo = todo[len(out["rows"]):]
    params = {"grid": [list(p) for p in points], "kind": kind, "method": "hybrid_lmc",
              "iters_per_chunk": plan.memory_iters,
              "what": ("peak_bytes_in_use after init + one chunk (updates from the first "
                       "iteration), one fresh process per point" if kind == "measured" else
                       "tree_bytes(jax.eval_shape(program.init)): the training state only "
                       "(planned, not measured; no peak statistics on this device)")}
    return {"params": params, "rows": rows, "summary": {"kind": kind}}


def device_info_subprocess() -> dict:
    """Device info from a child process, so this one leaves the accelerator untouched
    (the memory probes of section 5 need a fresh process with the whole device)."""
    return child(["device-info"], timeout=300)


def main(argv: list[str]) -> int:
    """Child entry points: ``python -m hybrid_lmc_jax.bench device-info | probe-memory REQ``."""
    if argv[:1] == ["device-info"]:
        out = device_info()
    elif argv[:1] == ["probe-memory"] and len(argv) == 2:
        out = _probe_memory(json.loads(argv[1]))
    else:
        sys.stderr.write("usage: python -m hybrid_lmc_jax.bench device-info | probe-memory "
                         "REQUEST_JSON (internal; use `hlmc bench`)\n")
        return 2
    print(_RESULT_MARK + json.dumps(clean_json(out)), flush=True)
    return 0

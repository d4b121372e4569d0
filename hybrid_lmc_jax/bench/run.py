"""``hlmc bench``'s run: the sections in order (section 5 first, while this process has
not touched the accelerator), each recorded with its card, commit and status, and
``bench.json`` / ``bench.md`` / ``bench.png`` rewritten after every section. A
KeyboardInterrupt stops the run after the section it lands in (recorded as
``interrupted``, with the rows and summary it kept if it raised
:class:`~hybrid_lmc_jax.bench.timing.SectionInterrupted`, as section 3 does) and
propagates: the CLI exits 130."""

from __future__ import annotations

import gc
import json
import os
import traceback
from collections.abc import Callable
from typing import Any

from hybrid_lmc_jax.bench.memory import device_info_subprocess, section_memory
from hybrid_lmc_jax.bench.newcomer import section_newcomer
from hybrid_lmc_jax.bench.peer import section_peer
from hybrid_lmc_jax.bench.physics import section_physics
from hybrid_lmc_jax.bench.plan import (
    SCHEMA,
    SECTIONS,
    SECTIONS_BY_NAME,
    BenchError,
    BenchOptions,
    Plan,
    make_plan,
)
from hybrid_lmc_jax.bench.report import evaluate_targets, read_changes, render_md, summary_lines
from hybrid_lmc_jax.bench.scaling import section_scaling
from hybrid_lmc_jax.bench.targets import result_files
from hybrid_lmc_jax.bench.time_to_target import section_time_to_target
from hybrid_lmc_jax.bench.timing import Budget, SectionInterrupted, err, log
from hybrid_lmc_jax.bench.updates import section_updates
from hybrid_lmc_jax.fileio import atomic_write_text, clean_json
from hybrid_lmc_jax.provenance import device_info, environment_record, now_iso

INTERRUPTED_KEPT = ("KeyboardInterrupt (Ctrl-C or a deadline's SIGINT) before the section "
                    "ended: what it measured until then is kept")
_RUNNERS: dict[str, Callable[[Plan, Budget], dict]] = {
    "physics": section_physics, "updates": section_updates,
    "time_to_target": section_time_to_target, "peer": section_peer, "memory": section_memory,
    "scaling": section_scaling, "newcomer": section_newcomer}


def _load_previous(path: str) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
        return doc if isinstance(doc, dict) and doc.get("schema") == SCHEMA else {}
    except (OSError, ValueError):
        return {}


def carried_sections(prev: dict, quick: bool, run_now) -> dict:
    """The sections of an earlier bench.json that this run keeps: those it does not run,
    and only from a run of the same mode (a quick run keeps none of a full one's, nor
    the other way round)."""
    if bool(prev.get("quick")) != bool(quick):
        return {}
    return {name: {**s, "carried_over": True}
            for name, s in (prev.get("sections") or {}).items()
            if name in _RUNNERS and SECTIONS_BY_NAME[name] not in run_now}


def _write(doc: dict, out: str, changes: str) -> None:
    os.makedirs(out, exist_ok=True)
    doc["targets"] = evaluate_targets(doc["sections"], result_files())
    clean = clean_json(doc)
    atomic_write_text(os.path.join(out, "bench.json"),
                      json.dumps(clean, indent=1, allow_nan=False) + "\n")
    atomic_write_text(os.path.join(out, "bench.md"), render_md(clean, changes))
    try:  # the figure is a view of the files above: its failure loses no result
        # imported here, not with the package: ``python -m hybrid_lmc_jax.bench.plots``
        # runs that module as a script, which the package must not have imported before
        from hybrid_lmc_jax.bench.plots import write_bench_png

        write_bench_png(clean, os.path.join(out, "bench.png"))
    except Exception as e:  # noqa: BLE001
        log(f"bench.png not written: {err(e)}")


def _run_section(n: int, plan: Plan, env_rec: dict) -> dict:
    name, title = SECTIONS[n]
    budget = Budget(plan.budget(n))
    log(f"section {n} {name}: start (budget {budget.seconds:.0f} s)")
    rec: dict[str, Any] = {"number": n, "title": title, "measured_at": now_iso(),
                           "card": env_rec.get("card"), "commit": env_rec.get("git_commit"),
                           "quick": plan.quick, "carried_over": False,
                           "budget_s": budget.seconds,
                           "trainer_xla_options": env_rec.get("trainer_xla_options")}
    try:
        out = _RUNNERS[name](plan, budget)
        rec.update(out)
        statuses = {r.get("status", "ok") for r in out.get("rows", [])}
        rec["status"] = "ok" if statuses <= {"ok"} else "partial"
        rec["error"] = None
    except SectionInterrupted as e:  # it kept what it measured; the bench still stops
        rec.update(e.partial, status="interrupted", error=INTERRUPTED_KEPT,
                   seconds=budget.elapsed)
        log(f"section {n} {name}: interrupted after {rec['seconds']:.1f} s, its rows kept")
        e.record = rec
        raise
    except Exception as e:  # noqa: BLE001 - recorded; the other sections still run
        rec.update(status="error", error=err(e), traceback=traceback.format_exc()[-4000:])
        log(f"section {n} {name}: FAILED {err(e)}")
    rec["seconds"] = budget.elapsed
    log(f"section {n} {name}: {rec['status']} in {rec['seconds']:.1f} s")
    gc.collect()
    return rec


def _interrupted(n: int, plan: Plan, env_rec: dict) -> dict:
    """The record of section ``n`` stopped by a KeyboardInterrupt that kept nothing."""
    return {"number": n, "title": SECTIONS[n][1], "status": "interrupted",
            "error": "KeyboardInterrupt", "measured_at": now_iso(),
            "card": env_rec.get("card"), "commit": env_rec.get("git_commit"),
            "quick": plan.quick, "carried_over": False}


def _check_settings() -> None:
    """The trainer's settings from the environment (HLMC_XLA_OPTIONS, HLMC_COMPILE_AHEAD,
    HLMC_LINALG, HLMC_CHUNK, HLMC_SOLVER_LOOP), checked before anything is measured or
    written: a bad one is a BenchError naming it."""
    from hybrid_lmc_jax import xla_options

    try:
        xla_options.checked()  # HLMC_XLA_OPTIONS, HLMC_LINALG and HLMC_SOLVER_LOOP
        xla_options.compile_ahead()
        xla_options.chunk_mode()
    except ValueError as e:
        raise BenchError(str(e)) from None


def run_bench(o: BenchOptions) -> dict:
    """Run the requested sections; returns the written document."""
    plan = make_plan(o)
    _check_settings()
    out = o.out
    json_path, md_path = os.path.join(out, "bench.json"), os.path.join(out, "bench.md")
    order = ([5] if 5 in o.sections else []) + [s for s in o.sections if s != 5]
    # section 5 needs the accelerator untouched by this process: ask a child first
    # (unless JAX is told to use the CPU only: then there is no accelerator to keep free)
    cpu_only = os.environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu"
    info = device_info_subprocess() if 5 in o.sections and not cpu_only else device_info()
    if o.devices is not None and o.devices > info["device_count"]:
        raise BenchError(f"--devices {o.devices}: only {info['device_count']} device(s) "
                         f"available ({info['card']})")
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise BenchError(f"cannot create {out}: {e.strerror or e}") from None
    changes = read_changes(md_path)
    prev = _load_previous(json_path)
    env_rec = environment_record(info, o.devices)
    log(f"{info['device_count']} x {info['card']} ({info['platform']}); commit "
        f"{env_rec['git_commit'][:10]}{' (dirty)' if env_rec['git_dirty'] else ''}; "
        f"sections {','.join(map(str, o.sections))}; out {out}")
    sections = carried_sections(prev, o.quick, o.sections)
    doc = {"schema": SCHEMA, "quick": o.quick, "environment": env_rec,
           "options": {"sections": list(o.sections), "reps": o.reps, "budget": o.budget,
                       "steps": o.steps, "train": dict(o.train), "devices": o.devices},
           "sections": sections}
    _write(doc, out, changes)
    for n in order:
        try:
            doc["sections"][SECTIONS[n][0]] = _run_section(n, plan, env_rec)
        except KeyboardInterrupt as e:  # a SectionInterrupted brings the section's record
            doc["sections"][SECTIONS[n][0]] = (getattr(e, "record", None)
                                              or _interrupted(n, plan, env_rec))
            _write(doc, out, changes)
            raise
        _write(doc, out, changes)
    print("\n".join(["", "hlmc bench summary", *summary_lines(doc),
                     f"wrote {json_path} and {md_path}"]), flush=True)
    return doc

"""The bench's report: ``bench.md`` (:func:`render_md`: the targets table of
:mod:`hybrid_lmc_jax.bench.targets`, one table a section, the ``## Changes`` section kept
verbatim) and the end-of-run summary lines; ``bench.png`` is
:mod:`hybrid_lmc_jax.bench.plots`."""

from __future__ import annotations

import math
import re

from hybrid_lmc_jax.bench.plan import SECTIONS
from hybrid_lmc_jax.bench.targets import evaluate_targets, result_word
from hybrid_lmc_jax.bench.timing import err
from hybrid_lmc_jax.training.memory import format_bytes

__all__ = ["CHANGES_DEFAULT", "CHANGES_HEADING", "evaluate_targets", "read_changes",
           "render_md", "summary_lines"]

CHANGES_HEADING = "## Changes"
CHANGES_DEFAULT = (
    "Record optimizations here: what changed, the numbers before and after, the card and "
    "the commit. `hlmc bench` keeps this section verbatim when it rewrites this file.\n")


def _fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}"
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:,.0f}"


def _rate(x) -> str:
    if x is None:
        return "n/a"
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if x >= scale:
            return f"{x / scale:.3g} {unit}"
    return f"{x:.3g}"


def _bytes(x) -> str:
    if x is None:
        return "n/a"
    return format_bytes(int(x))


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _section_line(s: dict) -> str:
    bits = [f"status **{s.get('status')}**"]
    if s.get("seconds") is not None:
        bits.append(f"{s['seconds']:.0f} s (budget {s.get('budget_s', 0):.0f} s)")
    bits.append(f"measured {s.get('measured_at')} on {s.get('card')}, commit "
                f"{str(s.get('commit'))[:10]}")
    if s.get("quick"):
        bits.append("--quick sizes")
    if s.get("trainer_xla_options"):  # absent from sections measured before it was kept
        bits.append(f"trainer programs compiled with {s['trainer_xla_options']}")
    if s.get("carried_over"):
        bits.append("carried over from an earlier run")
    line = "; ".join(bits) + "."
    if s.get("error"):
        line += f"\n\nError: `{s['error']}`"
    return line


def _md_physics(s: dict) -> str:
    p = s.get("params", {})
    rows = s.get("rows", [])
    ratio = s.get("summary", {}).get("env_over_reference", {})
    body = []
    for n in p.get("env_counts", sorted({r["envs"] for r in rows})):
        e = next((r for r in rows if r["model"] == "env" and r["envs"] == n), {})
        f = next((r for r in rows if r["model"] == "reference" and r["envs"] == n), {})
        body.append([f"{n:,}", _rate(e.get("physics_steps_per_s")),
                     _rate(e.get("env_steps_per_s")), _rate(f.get("physics_steps_per_s")),
                     _fmt(ratio.get(str(n)), 3), _fmt(e.get("compile_s")),
                     _fmt(f.get("compile_s")),
                     "; ".join(f"{x['model']}: {x.get('status')} {x.get('error', '')}".strip()
                               for x in (e, f) if x and x.get("status") != "ok") or "ok"])
    txt = (f"SATYRR env (velocity, case 1, LQR in the loop, zero policy action) vs the bare "
           f"two-wheel reference ({_fmt(p.get('reference_total_mass_kg'))} kg), "
           f"{p.get('physics_steps_per_call')} physics steps of {p.get('timestep_s')} s per "
           f"call ({p.get('ticks_per_call')} control ticks x {p.get('n_substeps')}), median "
           f"of {p.get('reps')}.\n\n")
    return txt + _table(["envs", "env physics steps/s", "env steps/s",
                         "reference physics steps/s", "env / reference", "env compile s",
                         "reference compile s", "notes"], body)


def _md_updates(s: dict) -> str:
    p = s.get("params", {})
    rows = s.get("rows", [])
    base = {r["batch"]: r for r in rows if r.get("status") == "ok"
            and r["members"] == min(p.get("members", [1]))}
    body = []
    for r in rows:
        b = base.get(r["batch"])
        ok = r.get("status") == "ok"
        body.append([f"{r['batch']:,}", str(r["members"]), _fmt(r.get("updates_per_s"), 4),
                     _fmt(r.get("member_updates_per_s"), 4),
                     _fmt(1e3 * r["s_per_update"], 3) if ok else "n/a",
                     _fmt(r["s_per_update"] / b["s_per_update"], 3) if ok and b else "n/a",
                     _fmt(r.get("compile_s")), r.get("status", "") +
                     (f": {r['error']}" if r.get("error") else "")])
    txt = (f"`trainer.update_phase`, a `lax.scan` of {p.get('updates_per_call')} gradient "
           f"steps per call, hidden {p.get('hidden')}, obs 15, act 1, each member its own "
           f"minibatch; an update is one gradient step of every member; median of "
           f"{p.get('reps')}.\n\n")
    return txt + _table(["batch", "M", "updates/s", "member updates/s", "ms/update",
                         "cost vs smallest M", "compile s", "status"], body)


def _md_ttt(s: dict) -> str:
    su, p = s.get("summary", {}), s.get("params", {})
    cfg = p.get("config", {})
    kv = [("target", f"rmse_x <= {_fmt(su.get('target_rmse_position'), 4)} "
                     f"({su.get('target_factor')} x LQR {_fmt(su.get('lqr_rmse_position'), 4)})"
                     ", no trial falling"),
          ("reached", _fmt(su.get("reached"))),
          ("best rmse_x", _fmt(su.get("best_rmse_position"), 4)),
          ("env steps to target", _fmt(su.get("env_steps_to_target"))),
          ("seconds to target (compile included, evaluation out)",
           _fmt(su.get("seconds_to_target"))),
          ("seconds to target without compilation", _fmt(su.get("seconds_to_target_no_compile"))),
          ("chunk execution seconds to target", _fmt(su.get("train_seconds_to_target"))),
          ("seconds to target, plain wall clock (with evaluations)",
           _fmt(su.get("seconds_to_target_with_eval"))),
          ("compile s (init + chunk)", _fmt(su.get("compile_s"))),
          ("evaluation compile s", _fmt(su.get("eval_compile_s"))),
          ("stopped by", str(su.get("stopped"))),
          ("run", f"{_fmt(su.get('env_steps_run'))} env steps, {_fmt(su.get('seconds_run'))} s"),
          ("config", ", ".join(f"{k}={v}" for k, v in cfg.items()))]
    return (_table(["", ""], [[a, b] for a, b in kv]) + "\n\nLearning curve (every "
            "evaluation, or an even subsample):\n\n" + _curve_table(s.get("rows", [])))


def _thin(points: list[dict], n: int = 16) -> list[dict]:
    if len(points) <= n:
        return points
    idx = sorted({round(i * (len(points) - 1) / (n - 1)) for i in range(n)})
    return [points[i] for i in idx]


def _curve_table(points: list[dict], who: str | None = None) -> str:
    rows = [[*([who] if who else []), _fmt(p.get("env_steps")), _fmt(p.get("wall_s")),
             _fmt(p.get("eval_rmse_position"), 4), _fmt(p.get("eval_return"), 4),
             _fmt(p.get("eval_fell"), 2)] for p in _thin(points)]
    head = ["env steps", "s (compile in, eval out)", "rmse_x", "return", "fell"]
    return _table([*(["who"] if who else []), *head], rows)


def _md_peer(s: dict) -> str:
    su, p = s.get("summary", {}), s.get("params", {})
    body = [["max eval return", _fmt(su.get("ours_max_return"), 4),
             _fmt(su.get("brax_max_return"), 4)],
            ["seconds to target return", _fmt(su.get("ours_seconds_to_target")),
             _fmt(su.get("brax_seconds_to_target"))],
            ["env steps to target return", _fmt(su.get("ours_env_steps_to_target")),
             _fmt(su.get("brax_env_steps_to_target"))]]
    txt = (f"Target return {_fmt(su.get('target_return'), 4)} (the best both reached "
           f"after training); brax / ours = **{_fmt(su.get('ratio_brax_over_ours'))}x**"
           + (f" ({su['no_ratio_because']})" if su.get("no_ratio_because") else "")
           + f"; run to {_fmt(su.get('env_steps'))} env steps. {p.get('clocks', '')}.\n\n")
    if su.get("brax_stopped_by"):
        txt += (f"brax was stopped by the {su['brax_stopped_by']} before it reached those "
                "env steps: its numbers are a lower bound on its time.\n\n")
    txt += _table(["", "ours (sac, M=1)", "brax sac"], body)
    rows = [r for r in s.get("rows", []) if r.get("status", "ok") == "ok"]
    ours = [r for r in rows if r.get("who") == "ours"]
    brax = [r for r in rows if r.get("who") == "brax"]
    if ours or brax:
        parts = [_curve_table(c, w) for w, c in (("ours", ours), ("brax", brax)) if c]
        txt += "\n\nCurves:\n\n" + "\n\n".join(parts)
    um = p.get("unmatched") or []
    if um:
        txt += "\n\nNot matched:\n" + "\n".join(f"- {u}" for u in um)
    return txt


def _md_memory(s: dict) -> str:
    p = s.get("params", {})
    body = []
    for r in s.get("rows", []):
        pl = r.get("planned") or {}
        temp = (r.get("compiled_chunk") or {}).get("temp_size_in_bytes")
        body.append([f"{r['envs']:,}", f"{r['buffer']:,}", _bytes(r.get("peak_bytes")),
                     _bytes(r.get("planned_bytes")), _bytes(pl.get("replay buffer")),
                     _bytes(pl.get("agents")), _bytes(pl.get("env states")), _bytes(temp),
                     r.get("status", "") + (f": {r['error']}" if r.get("error") else "")])
    txt = f"Kind: **{p.get('kind')}**. {p.get('what', '')}.\n\n"
    return txt + _table(["envs", "buffer", "peak (measured)", "planned state",
                         "replay buffer", "agents", "env states", "chunk temp (compiler)",
                         "status"], body)


def _md_scaling(s: dict) -> str:
    p = s.get("params", {})
    body = [[r["what"], str(r["devices"]), _rate(r.get("rate")), r.get("unit", ""),
             _fmt(r.get("median_s"), 4), _fmt(r.get("efficiency"), 3),
             r.get("status", "") + (f": {r['error']}" if r.get("error") else "")]
            for r in s.get("rows", [])]
    txt = (f"Strong scaling: the same global work on 1, 2, 4, ... devices (of "
           f"{p.get('available')} available); efficiency = rate(d) / (d x rate(1)). "
           f"{p.get('what', '')}\n\n")
    return txt + _table(["what", "devices", "rate", "unit", "median s", "efficiency",
                         "status"], body)


def _secs(x) -> str:
    """Seconds: whole ones from 100 s on (1,368, not 1.37e+03)."""
    return "n/a" if x is None else f"{x:,.0f}" if abs(x) >= 100 else _fmt(x)


def _pct(x) -> str:
    return "n/a" if x is None else f"{x:+.0%}"


def _md_newcomer(s: dict) -> str:
    su, p = s.get("summary", {}), s.get("params", {})
    m = p.get("machine") or {}
    la0, la1 = su.get("load_avg_start"), su.get("load_avg_end")
    kv = [("command", f"`{' '.join(p.get('command') or [])}` (the Makefile: "
                      f"`{p.get('makefile')}`), JAX_PLATFORMS={p.get('jax_platforms')}"
                      + (f", XLA_FLAGS=`{p['xla_flags']}`" if p.get("xla_flags") else "")
                      + (f", HLMC_XLA_OPTIONS=`{p['trainer_xla_options']}`"
                         if p.get("trainer_xla_options") else "")
                      + ("; no compilation cache (JAX_COMPILATION_CACHE_DIR dropped)"
                         if p.get("compilation_cache_dropped") else "")),
          ("machine", f"{m.get('cpu_model')}; {m.get('cpus_usable')} usable of "
                      f"{m.get('cpu_count')} CPUs"),
          ("load average 1/5/15 min, start -> end",
           f"{', '.join(map(str, la0 or []))} -> {', '.join(map(str, la1 or []))}"),
          ("wall clock, start to exit (compilation included)", _secs(su.get("wall_s"))),
          ("first progress line (compilation + first chunk) at s",
           _secs(su.get("first_progress_s"))),
          ("bar ended at s", _secs(su.get("bar_end_s"))),
          ("after the bar (export, curve, clip) s", _secs(su.get("after_bar_s"))),
          ("env steps", f"{_fmt(su.get('env_steps_done'))} of {_fmt(su.get('total_steps'))}"),
          ("stopped", f"stopped: {su['stopped']}" if su.get("stopped") else
           f"no (exit code {su.get('returncode')})"),
          ("ETA error, first line", _pct(su.get("eta_first_error"))),
          ("ETA error, worst line after the first",
           f"{_pct(su.get('eta_worst_error'))} at {_secs(su.get('eta_worst_at_s'))} s "
           f"({_secs(su.get('eta_worst_abs_s'))} s off; {su.get('eta_lines')} ETA lines)"),
          ("policy.npz (best evaluation): rmse_x, fell",
           f"{_fmt(su.get('policy_rmse_position'), 4)}, {_fmt(su.get('policy_fell'), 2)} "
           f"(at {_fmt(su.get('policy_env_steps'))} env steps)"),
          ("final evaluation: rmse_x, fell",
           f"{_fmt(su.get('policy_final_rmse_position'), 4)}, "
           f"{_fmt(su.get('policy_final_fell'), 2)}"),
          ("LQR on the same trials: rmse_x, fell",
           f"{_fmt(su.get('lqr_rmse_position'), 4)}, {_fmt(su.get('lqr_fell'), 2)}"
           + (f" ({su['lqr_error']})" if su.get("lqr_error") else "")),
          (f"fresh trials ({_fmt(su.get('heldout_trials'))}, hlmc eval --seed "
           f"{_fmt(su.get('heldout_seed'))}): policy.npz rmse_x, fell; the LQR's",
           f"{_fmt(su.get('heldout_policy_rmse_position'), 4)}, "
           f"{_fmt(su.get('heldout_policy_fell'), 2)}; LQR "
           f"{_fmt(su.get('heldout_lqr_rmse_position'), 4)}, "
           f"{_fmt(su.get('heldout_lqr_fell'), 2)}"
           + (f" ({su['heldout_error']})" if su.get("heldout_error") else ""))]
    txt = _table(["", ""], [[a, b] for a, b in kv])
    prog = [r for r in s.get("rows", []) if r.get("kind") == "progress"]
    if prog:
        body = [[str(r.get("line")), _secs(r.get("t_s")),
                 _fmt(None if r.get("steps") is None else int(r["steps"])),
                 _fmt(r.get("rate")), _secs(r.get("eta_s")), _secs(r.get("actual_left_s")),
                 _pct(r.get("eta_error"))] for r in _thin(prog)]
        txt += ("\n\nThe progress lines (every one, or an even subsample): the ETA printed "
                "against the time the bar then took to its end.\n\n"
                + _table(["line", "at s", "env steps", "steps/s", "ETA s", "actual s",
                          "error"], body))
    return txt


_MD = {"physics": _md_physics, "updates": _md_updates, "time_to_target": _md_ttt,
       "peer": _md_peer, "memory": _md_memory, "scaling": _md_scaling,
       "newcomer": _md_newcomer}


def _cards_line(doc: dict) -> list[str]:
    """One line naming the card of each section when they differ (a section carried over
    from a run on another card): every ratio is within one section, so within one card."""
    by_card: dict[str, list[str]] = {}
    for n, (name, _) in SECTIONS.items():
        s = (doc.get("sections") or {}).get(name)
        if s and s.get("card"):
            by_card.setdefault(str(s["card"]), []).append(str(n))
    if len(by_card) < 2:
        return []
    return ["- sections by card (each section's ratios are within one card): "
            + "; ".join(f"{', '.join(ns)} on {c}" for c, ns in by_card.items())]


def render_md(doc: dict, changes: str) -> str:
    env = doc.get("environment") or {}
    v = env.get("versions", {})
    dirty = env.get("git_dirty")
    lines = ["# hlmc bench", "",
             f"- card: **{env.get('card')}** ({env.get('platform')}), devices: "
             f"{env.get('device_count')} (used {env.get('devices_used')})",
             f"- commit: `{env.get('git_commit')}`"
             + (" (dirty tree)" if dirty else "" if dirty is False else " (tree state unknown)"),
             f"- date: {env.get('date')}",
             "- versions: " + ", ".join(f"{k} {x}" for k, x in v.items()),
             f"- mode: {'--quick (tiny sizes: the numbers mean nothing)' if doc.get('quick') else 'full'}",
             "- figure: `bench.png`, one panel a section (`python -m "
             "hybrid_lmc_jax.bench.plots bench.json` redraws it)",
             *([f"- persistent compilation cache: `{env['compilation_cache']}` (compile "
                "times below may be cache loads)"] if env.get("compilation_cache") else []),
             *_cards_line(doc),
             "", "Written by `hlmc bench` (`hybrid_lmc_jax/bench/`; its docstrings say how "
             "every number is measured).", "", "## Targets", ""]
    trows = [[t.get("id", ""), t["name"], result_word(t), t.get("figure", "n/a"),
              t.get("note", ""), t.get("source", "")] for t in doc.get("targets", [])]
    lines += ["Goals: issue 28's five (speed; goal 5 in three rows), issue 25's item 5 and "
              "the earlier env-throughput target. Each figure is from the section or the "
              "file named as its source, with that card, commit and date.", "",
              _table(["goal", "target", "result", "figure", "by how much", "source"], trows),
              ""]
    for n, (name, title) in SECTIONS.items():
        s = (doc.get("sections") or {}).get(name)
        lines += [f"## {n}. {title}", ""]
        if not s:
            lines += ["Not run yet.", ""]
            continue
        lines += [_section_line(s), ""]
        if s.get("rows") or s.get("summary"):
            try:
                lines += [_MD[name](s), ""]
            except Exception as e:  # noqa: BLE001 - a rendering bug must not lose the JSON
                lines += [f"(table could not be rendered: {err(e)})", ""]
    text = "\n".join(lines).rstrip() + "\n\n"
    return text + changes.rstrip() + "\n"


def read_changes(md_path: str) -> str:
    """The ``## Changes`` section of an existing bench.md, verbatim (to the end of the
    file), or a fresh one."""
    try:
        with open(md_path, encoding="utf-8") as f:
            text = f.read()
    except OSError:
        return f"{CHANGES_HEADING}\n\n{CHANGES_DEFAULT}"
    m = re.search(r"^## Changes[ \t]*$", text, flags=re.M)
    if not m:
        return f"{CHANGES_HEADING}\n\n{CHANGES_DEFAULT}"
    return text[m.start():]


def summary_lines(doc: dict) -> list[str]:
    S = doc["sections"]
    lines = []

    def g(name, *keys):
        x = (S.get(name) or {}).get("summary") or {}
        for k in keys:
            x = x.get(k) if isinstance(x, dict) else None
        return x

    for n, (name, _) in SECTIONS.items():
        s = S.get(name)
        if not s:
            continue
        st = s.get("status") + (" (carried over)" if s.get("carried_over") else "")
        if name == "physics":
            best = max((r.get("physics_steps_per_s") or 0 for r in s.get("rows", [])
                        if r.get("model") == "env"), default=0)
            key = f"env best {_rate(best)} physics steps/s; env/ref " + ", ".join(
                f"{k}: {v:.2f}" for k, v in (g(name, "env_over_reference") or {}).items())
        elif name == "updates":
            key = "cost ratio " + ", ".join(
                f"batch {k}: M={v['members'][1]}/M={v['members'][0]} {v['cost_ratio']:.2f}"
                for k, v in (g(name, "cost_ratio_max_over_min_members") or {}).items())
        elif name == "time_to_target":
            key = (f"target {_fmt(g(name, 'target_rmse_position'), 4)}, best "
                   f"{_fmt(g(name, 'best_rmse_position'), 4)}, seconds "
                   f"{_fmt(g(name, 'seconds_to_target'))}")
        elif name == "peer":
            key = f"brax/ours {_fmt(g(name, 'ratio_brax_over_ours'))}"
        elif name == "newcomer":
            key = (f"{_secs(g(name, 'wall_s'))} s on {g(name, 'cpus_usable')} CPU(s)"
                   + (f", stopped: {g(name, 'stopped')}" if g(name, "stopped") else "")
                   + f"; policy rmse_x {_fmt(g(name, 'policy_rmse_position'), 4)} vs LQR "
                   f"{_fmt(g(name, 'lqr_rmse_position'), 4)}; worst ETA error "
                   f"{_pct(g(name, 'eta_worst_error'))}")
        elif name == "scaling":
            key = f"efficiency on {g(name, 'devices')} devices: " + ", ".join(
                f"{k} {_fmt(v, 3)}" for k, v in (g(name, "efficiency_at_max") or {}).items())
        else:
            key = f"{g(name, 'kind')}: " + ", ".join(
                f"{r['envs']}x{r['buffer']} peak {_bytes(r.get('peak_bytes'))} planned "
                f"{_bytes(r.get('planned_bytes'))}" for r in s.get("rows", [])
                if r.get("status") == "ok")
        lines.append(f"{n} {name:<15} {st:<24} {key}")
    for t in doc.get("targets", []):
        res = "PASS" if t["pass"] else "MISS" if t["pass"] is False else "n/a "
        lines.append(f"target {res}  {t.get('id', '')} {t['name']}: {t.get('note', '')}")
    return lines

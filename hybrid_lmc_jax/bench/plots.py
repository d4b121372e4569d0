"""``bench.png``: the figures of ``hlmc bench`` (written beside bench.md / bench.json): the
report's figure half (:mod:`hybrid_lmc_jax.bench.report` writes the markdown).

Six panels, one per section but scaling, each drawn from bench.json alone: (1) physics
steps/s of the env and the bare reference against the number of envs; (2) an update's
cost relative to M = 1 against M, per batch, with the 1.3 x target; (3) time to target:
the position RMSE of ``hybrid_lmc`` against wall-clock, with the LQR's and the target's;
(4) the peer: the evaluation return of ours and brax's SAC against wall-clock, with the
common return; (5) peak device memory of each measured point beside its planned state;
(7) the CPU newcomer: the ETA each progress line printed and the time the bar then took,
against the seconds since ``make train``'s training started, with the 20 % band.
A section that did not run (or failed) gets a panel that says so.

    python -m hybrid_lmc_jax.bench.plots experiments/results/bench.json   # -> bench.png
"""

from __future__ import annotations

import json
import os
import sys

from hybrid_lmc_jax.evaluation.plots import _figure, save_figure

MIB = 2.0 ** 20


def _missing(ax, sec: dict | None) -> None:
    why = "not run" if not sec else f"status {sec.get('status')}"
    ax.text(0.5, 0.5, why, ha="center", va="center", transform=ax.transAxes)
    ax.set_xticks([])
    ax.set_yticks([])


def _usable(sec: dict | None) -> bool:
    # "interrupted" with rows: section 3 stopped by a SIGINT keeps its curve so far
    return (bool(sec) and sec.get("status") in ("ok", "partial", "interrupted")
            and bool(sec.get("rows")))


def _ok(rows: list[dict]) -> list[dict]:
    return [r for r in rows if r.get("status", "ok") == "ok"]


def physics_panel(ax, sec: dict) -> None:
    for model, style in (("env", "o-"), ("reference", "s--")):
        rows = sorted((r for r in _ok(sec["rows"]) if r.get("model") == model),
                      key=lambda r: r["envs"])
        if rows:
            ax.plot([r["envs"] for r in rows], [r["physics_steps_per_s"] / 1e6 for r in rows],
                    style, label="SATYRR env + LQR" if model == "env" else "bare reference")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("envs")
    ax.set_ylabel("M physics steps / s")
    ax.legend(fontsize=8)


def updates_panel(ax, sec: dict) -> None:
    rows = _ok(sec["rows"])
    for batch in sorted({r["batch"] for r in rows}):
        pts = sorted((r for r in rows if r["batch"] == batch), key=lambda r: r["members"])
        one = next((r["s_per_update"] for r in pts if r["members"] == 1), None)
        if one:
            ax.plot([r["members"] for r in pts], [r["s_per_update"] / one for r in pts], "o-",
                    label=f"batch {batch:,}")
    ax.axhline(1.3, color="k", ls=":", lw=1, label="target at batch 256 (1.3 x)")
    ax.set_xlabel("ensemble members M")
    ax.set_ylabel("cost per update / M = 1")
    ax.legend(fontsize=8)


def time_to_target_panel(ax, sec: dict) -> None:
    rows = sorted(sec["rows"], key=lambda r: r["wall_s"])
    ax.plot([r["wall_s"] for r in rows], [r["eval_rmse_position"] for r in rows], "o-",
            label="hybrid_lmc")
    s = sec.get("summary") or {}
    if s.get("lqr_rmse_position") is not None:
        ax.axhline(s["lqr_rmse_position"], color="C1", ls="--", lw=1, label="LQR")
    if s.get("target_rmse_position") is not None:
        ax.axhline(s["target_rmse_position"], color="k", ls=":", lw=1,
                   label=f"target ({s.get('target_factor', 0.6):g} x LQR)")
    ax.axvline(60, color="0.6", lw=1, label="60 s")
    ax.set_ylim(bottom=0)
    ax.set_xlabel("s (compilation in, evaluation out)")
    ax.set_ylabel("position RMSE (m)")
    ax.legend(fontsize=8)


def peer_panel(ax, sec: dict) -> None:
    for who, style in (("ours", "o-"), ("brax", "s--")):
        rows = sorted((r for r in sec["rows"] if r.get("who") == who),
                      key=lambda r: r["wall_s"])
        if rows:
            ax.plot([r["wall_s"] for r in rows], [r["eval_return"] for r in rows], style,
                    label="ours (sac)" if who == "ours" else "brax sac.train")
    target = (sec.get("summary") or {}).get("target_return")
    if target is not None:
        ax.axhline(target, color="k", ls=":", lw=1, label="common return")
    ax.set_xlabel("s (compilation in, evaluation out)")
    ax.set_ylabel("evaluation return")
    ax.legend(fontsize=8)


def memory_panel(ax, sec: dict) -> None:
    rows = [r for r in _ok(sec["rows"]) if r.get("peak_bytes") is not None]
    if not rows:  # a CPU run plans the points without measuring them
        rows = sec["rows"]
    labels = [f"{r['envs']:,} x {r['buffer']:,}" for r in rows]
    xs = range(len(rows))
    peak = [(r.get("peak_bytes") or 0) / MIB for r in rows]
    planned = [(r.get("planned_bytes") or 0) / MIB for r in rows]
    ax.bar([x - 0.2 for x in xs], peak, 0.4, label="peak (measured)")
    ax.bar([x + 0.2 for x in xs], planned, 0.4, label="planned state")
    ax.set_xticks(list(xs), labels, rotation=30, ha="right", fontsize=7)
    ax.set_xlabel("envs x buffer transitions")
    ax.set_ylabel("MiB")
    ax.legend(fontsize=8)


def newcomer_panel(ax, sec: dict) -> None:
    rows = [r for r in sec["rows"] if r.get("kind") == "progress"
            and r.get("actual_left_s") is not None]
    if not rows:
        ax.text(0.5, 0.5, "no ETA line with an end", ha="center", va="center",
                transform=ax.transAxes)
        return
    t = [r["t_s"] for r in rows]
    actual = [r["actual_left_s"] for r in rows]
    ax.fill_between(t, [0.8 * a for a in actual], [1.2 * a for a in actual], color="C0",
                    alpha=0.15, label="actual +- 20 %")
    ax.plot(t, actual, "-", color="C0", label="time the bar then took")
    ax.plot(t, [r["eta_s"] for r in rows], "o--", color="C1", label="ETA printed")
    wall = (sec.get("summary") or {}).get("wall_s")
    title = f"wall {wall:.0f} s" if wall else ""
    ax.axvline(600, color="0.6", lw=1, label="600 s" + (f" ({title})" if title else ""))
    ax.set_ylim(bottom=0)
    ax.set_xlabel("s since the training started")
    ax.set_ylabel("s left")
    ax.legend(fontsize=8)


PANELS = (("physics", "1. physics throughput", physics_panel),
          ("updates", "2. ensemble update cost", updates_panel),
          ("time_to_target", "3. time to target", time_to_target_panel),
          ("peer", "4. ours vs brax's SAC", peer_panel),
          ("memory", "5. device memory of a training", memory_panel),
          ("newcomer", "7. make train on the CPU: ETA", newcomer_panel))


def bench_figure(doc: dict):
    """The figure of a bench.json document (a dict)."""
    fig, axes = _figure(2, 4, (20, 8.5))
    sections = doc.get("sections") or {}
    for ax, (name, title, draw) in zip(list(axes.flat)[:len(PANELS)], PANELS, strict=True):
        sec = sections.get(name)
        ax.set_title(title)
        if _usable(sec):
            draw(ax, sec)
            ax.grid(alpha=0.3)
        else:
            _missing(ax, sec)
    env = doc.get("environment") or {}
    cards = sorted({s.get("card") for s in sections.values() if s.get("card")})
    for ax in list(axes.flat)[len(PANELS):]:
        ax.axis("off")
    axes.flat[len(PANELS)].text(0, 0.9, "\n".join([
        "hlmc bench" + (" (--quick: the numbers mean nothing)" if doc.get("quick") else ""),
        f"cards: {', '.join(cards) or env.get('card')}",
        f"latest commit: {str(env.get('git_commit'))[:10]}",
        f"date: {env.get('date')}",
        "each section's own card, commit and date: bench.md"]), va="top", fontsize=9)
    return fig


def write_bench_png(doc: dict, path: str) -> str:
    """Render ``doc`` to ``path`` (atomically)."""
    return save_figure(bench_figure(doc), path)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m hybrid_lmc_jax.bench.plots BENCH.json", file=sys.stderr)
        return 2
    try:
        with open(args[0]) as f:
            doc = json.load(f)
    except (OSError, ValueError) as e:
        print(f"bench.plots: cannot read {args[0]}: {e}", file=sys.stderr)
        return 1
    out = os.path.join(os.path.dirname(os.path.abspath(args[0])), "bench.png")
    print(write_bench_png(doc, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

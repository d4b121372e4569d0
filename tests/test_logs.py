"""Host-side logs: JSON lines, TensorBoard, non-TTY progress summaries, learning-curve PNG."""

import io
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax.training import (
    JsonlLogger,
    Progress,
    TensorBoardLogger,
    plot_learning_curve,
    read_jsonl,
)
from hybrid_lmc_jax.training import checkpoint as ckpt_mod

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_jsonl_appends_and_converts(tmp_path):
    path = tmp_path / "logs" / "metrics.jsonl"
    with JsonlLogger(path) as log:
        rec = log.log(
            {
                "env_steps": np.int64(4096),
                "ret": jnp.float32(1.5),
                "rmse": np.float32(0.25),
                "nan": float("nan"),
                "inf": np.float64("inf"),
                "vec": jnp.arange(3),
                "ok": True,
            }
        )
    assert rec["nan"] is None and rec["inf"] is None and rec["vec"] == [0, 1, 2]
    with JsonlLogger(path) as log:  # a resumed run appends
        log.log({"env_steps": 8192, "ret": jnp.float32(2.0)})
    lines = path.read_text().splitlines()
    assert len(lines) == 2
    first = json.loads(lines[0])  # strict JSON: would fail on a bare NaN token
    assert first == {
        "env_steps": 4096,
        "ret": 1.5,
        "rmse": 0.25,
        "nan": None,
        "inf": None,
        "vec": [0, 1, 2],
        "ok": True,
    }
    assert type(first["env_steps"]) is int and json.loads(lines[1])["env_steps"] == 8192


def test_jsonl_resumes_after_partial_line(tmp_path):
    path = tmp_path / "m.jsonl"
    path.write_text('{"a": 1}\n{"a": 2, "b')  # the previous run died mid-line
    with JsonlLogger(path) as log:
        log.log({"a": 3})
    assert [r["a"] for r in read_jsonl(path)] == [1, 3]


def test_tensorboard_writes_events(tmp_path):
    with TensorBoardLogger(tmp_path / "tb") as tb:
        assert tb.enabled
        tb.log(10, {"ret": np.float32(1.0), "name": "skip me", "alpha": jnp.float32(0.2)})
    assert any(f.startswith("events.out.tfevents") for f in os.listdir(tmp_path / "tb"))


def test_progress_non_tty_prints_throttled_summaries(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    out = io.StringIO()  # not a TTY: no bar
    p = Progress(1_000_000, desc="train", interval=3600.0, file=out)
    assert p.disable
    p.update(250_000, ret=np.float32(12.345678), rmse=0.0412, devices="1xcpu")
    p.update(250_000, ret=20.0)  # within the interval: no new line
    p.update(250_000)
    p.close()
    p.close()  # idempotent
    lines = out.getvalue().splitlines()
    assert len(lines) == 2  # first update, and close
    assert lines[0].startswith("train: 250k/1M steps (25%)") and "steps/s" in lines[0]
    assert "ret=12.35" in lines[0] and "rmse=0.0412" in lines[0] and "devices=1xcpu" in lines[0]
    assert lines[1].startswith("train: 750k/1M steps (75%)") and "ret=20" in lines[1]


def test_progress_of_a_resumed_run_counts_only_its_own_steps_in_the_rate(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    out = io.StringIO()
    p = Progress(1_000, desc="train", interval=3600.0, file=out, initial=600)
    t0 = p._t0
    p.update(100)
    line = p.summary(now=t0 + 10.0)  # 100 steps in 10 s, not 700
    assert line.startswith("train: 700/1k steps (70%) 10 steps/s eta ?"), line


def test_progress_of_a_finished_resumed_run_prints_nothing_but_one_that_steps_does(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    out = io.StringIO()
    with Progress(1_000, desc="train", interval=3600.0, file=out, initial=1_000):
        pass  # nothing left to train: no "took 0.0s" line
    assert out.getvalue() == ""
    with Progress(1_000, desc="train", interval=3600.0, file=out, initial=900) as p:
        p.update(100)
    assert out.getvalue().count("train: 1k/1k steps (100%)") == 2  # first update, close


def test_progress_rate_and_eta_leave_out_the_time_before_the_first_update(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    import hybrid_lmc_jax.training.logs as logs_mod

    clock = iter([100.0, 160.0, 170.0])  # t0; first update after 60 s (a compile); then 10 s
    monkeypatch.setattr(logs_mod.time, "monotonic", lambda: next(clock))
    p = Progress(1_000, desc="train", interval=3600.0, file=io.StringIO())
    p.update(100)  # at 160: one chunk of 100 steps, with the compilation in it
    assert p.summary(now=160.0).startswith("train: 100/1k steps (10%) 1.67 steps/s eta ?")
    p.update(100)  # at 170: the second chunk took 10 s
    line = p.summary(now=170.0)
    assert line.startswith("train: 200/1k steps (20%) 10 steps/s eta 80.0s"), line


def test_progress_interval_zero_and_ci(monkeypatch):
    monkeypatch.setenv("CI", "true")

    class FakeTTY(io.StringIO):
        def isatty(self):
            return True

    out = FakeTTY()
    with Progress(10, interval=0.0, file=out) as p:  # CI=true wins over a TTY
        for _ in range(3):
            p.update(2, loss=1.0)
    assert p.disable and len(out.getvalue().splitlines()) == 4


def test_progress_bar_on_tty(monkeypatch):
    monkeypatch.delenv("CI", raising=False)

    class FakeTTY(io.StringIO):
        def isatty(self):
            return True

    out = FakeTTY()
    with Progress(100, desc="bar", file=out) as p:
        p.update(50, alpha=0.2)
    assert not p.disable and "bar" in out.getvalue() and "alpha=0.2" in out.getvalue()


def records():
    recs = []
    for seed in range(3):
        for step in range(0, 50_000, 10_000):
            recs.append(
                {
                    "seed": seed,
                    "env_steps": step,
                    "eval_return": step / 1e3 + seed,
                    "rmse": float("nan") if step == 0 else 1.0 / (1 + step),
                }
            )
    return recs


def test_plot_writes_png_atomically(tmp_path, monkeypatch):
    jl = tmp_path / "m.jsonl"
    with JsonlLogger(jl) as log:
        for r in records():
            log.log(r)
    out = plot_learning_curve(jl, tmp_path / "curve.png", ys=("eval_return", "rmse"))
    data = (tmp_path / "curve.png").read_bytes()
    assert (
        out == str(tmp_path / "curve.png") and data.startswith(PNG_SIGNATURE) and len(data) > 1000
    )

    # written through the atomic helper: a crash before the rename leaves the old file
    def boom(src, dst):
        raise OSError("crash")

    monkeypatch.setattr(ckpt_mod.os, "replace", boom)
    with pytest.raises(OSError):
        plot_learning_curve(records(), tmp_path / "curve.png", ys="eval_return", group="seed")
    assert (tmp_path / "curve.png").read_bytes() == data
    assert sorted(os.listdir(tmp_path)) == ["curve.png", "m.jsonl"]


def test_plot_rejects_missing_series(tmp_path):
    with pytest.raises(ValueError, match="eval_return"):
        plot_learning_curve([{"env_steps": 1}], tmp_path / "x.png")


def signal_records(fused=True, learning_from=10_000, hot=False):
    """Records of a training's chunks, as loop writes them (eq. (3)'s w only when fused);
    ``hot``: a temperature that runs away (x 10 per 10k steps)."""
    recs = []
    for seed in range(2):
        for step in range(0, 50_000, 10_000):
            r = {"seed": seed, "env_steps": step, "learning": float(step >= learning_from),
                 "alpha": (0.5 * 10 ** (step / 1e4 * hot)) if step >= learning_from else 0.0,
                 "entropy": 0.1 * seed,
                 "eval_return": 100.0, "eval_tau_phi_mean": 0.1, "eval_tau_phi_std": 0.3,
                 "eval_reward_tracking": -1.0, "eval_reward_in_band": 90.0,
                 "eval_reward_improving": 11.0}
            if fused:
                r.update(eval_w=0.3 + seed * 0.1, eval_var_pi=0.9, eval_var_members=0.8,
                         eval_var_disagreement=0.1, eval_mu_pi_share=0.2,
                         eval_mu_h_share=-0.05)
            recs.append(r)
    return recs


def _titles(fig):
    return [ax.get_title() for ax in fig.axes if ax.axison]


def test_learning_signals_panels_and_the_skipped_ones():
    from hybrid_lmc_jax.training.curves import learning_signals_figure

    base = [{"eval_reward_in_band": 95.0, "eval_reward_tracking": -0.5}]
    fig = learning_signals_figure(signal_records(), baseline=base)
    titles = _titles(fig)
    assert len(titles) == 9 and titles[0].startswith("eq. (3): w") and titles[1].startswith(
        "eq. (5)") and titles[2].startswith("eq. (3): \u03bc_\u03c6")
    axes = dict(zip(titles, fig.axes, strict=False))
    axes["eq. (3)"] = axes[titles[0]]
    w = axes["eq. (3)"].get_lines()
    assert len(w) == 1 and np.allclose(w[0].get_ydata(), 0.35)  # the mean over 2 seeds
    (alpha,) = [ax for t, ax in axes.items() if t.startswith("temperature")]
    assert np.all(alpha.get_lines()[0].get_xdata() >= 10_000)  # not the warm-up's zeros
    assert alpha.get_yscale() == "linear"  # a calm temperature
    assert axes["eq. (3)"].get_ylim() == (0.0, 1.0)
    shares = axes[titles[2]].get_lines()  # mu_phi's two parts: solid ensemble, dashed LQR
    assert [ln.get_linestyle() for ln in shares] == ["-", "--"]
    assert np.allclose(shares[0].get_ydata(), 0.2) and np.allclose(shares[1].get_ydata(), -0.05)
    hot = learning_signals_figure(signal_records(hot=True))
    assert [ax.get_yscale() for ax in hot.axes if ax.get_title().startswith("temp")] == ["log"]
    in_band = axes["eq. (6) in-band indicator / episode"]
    dashed = [ln for ln in in_band.get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == 1 and np.allclose(dashed[0].get_ydata(), 95.0)  # the LQR's
    # without fusion (sac, ddpg, lqr, *_lqr): no w nor var_Pi panel, the rest kept
    plain = _titles(learning_signals_figure(signal_records(fused=False)))
    assert len(plain) == 6 and not any(t.startswith(("eq. (3)", "eq. (5)")) for t in plain)
    ddpg = [{k: v for k, v in r.items() if k not in ("alpha", "entropy")}
            for r in signal_records(fused=False)]
    assert len(_titles(learning_signals_figure(ddpg))) == 4
    with pytest.raises(ValueError, match="learning signal"):
        learning_signals_figure(records())


def test_learning_curve_writes_the_signals_beside_it_only_when_there_are_some(tmp_path):
    plot_learning_curve(signal_records(), tmp_path / "learning_curve.png", ys="eval_return")
    data = (tmp_path / "learning_signals.png").read_bytes()
    assert data.startswith(PNG_SIGNATURE) and len(data) > 1000
    other = tmp_path / "other"
    plot_learning_curve(records(), other / "curve.png", ys="eval_return")
    assert os.listdir(other) == ["curve.png"]
    plot_learning_curve(signal_records(), other / "curve.png", ys="eval_return", signals=False)
    assert os.listdir(other) == ["curve.png"]

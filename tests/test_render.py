"""Clips (hybrid_lmc_jax.evaluation.render): frames rendered headless on the CPU, the GIF's
frame count and size, ``hlmc eval --video`` end to end, its bad options failing before any
rollout with one line, the error naming MUJOCO_GL where no GL works, and the learning
curve's dashed LQR line (training.logs)."""

import importlib.util
import os

import numpy as np
import pytest
from PIL import Image

from hybrid_lmc_jax import run_eval
from hybrid_lmc_jax.cli import main
from hybrid_lmc_jax.evaluation import render
from hybrid_lmc_jax.training.curves import learning_curve_figure, plot_learning_curve

HAS_AV = importlib.util.find_spec("av") is not None


@pytest.fixture(autouse=True)
def _fresh_backend():
    """Each test picks the GL backend itself (some change MUJOCO_GL)."""
    render.gl_backend.cache_clear()
    yield
    render.gl_backend.cache_clear()


def _need_gl() -> str:
    try:
        return render.gl_backend()[0]
    except render.RenderError as e:
        pytest.skip(f"no OpenGL here: {e}")


def _run(args, capsys):
    try:
        code = main([str(a) for a in args])
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def _lqr_config(episode_time=0.2, plant="satyrr"):
    from hybrid_lmc_jax.envs import EnvConfig
    from hybrid_lmc_jax.evaluation.evaluate import lqr_setup
    from hybrid_lmc_jax.robot import SimOptions

    return lqr_setup(EnvConfig(task="velocity", episode_time=episode_time,
                               sim=SimOptions(plant=plant)))[0]


def _gif(path):
    im = Image.open(path)
    return im, im.n_frames


def _total_ms(im) -> int:
    total = 0
    for i in range(im.n_frames):
        im.seek(i)
        total += im.info["duration"]
    return total


# ----------------------------------------------------------------------------- frames


def test_two_panel_gif_of_the_same_trial_has_its_frames_size_and_rate(tmp_path):
    _need_gl()
    from hybrid_lmc_jax.evaluation.mujoco_engine import lqr_raw
    from hybrid_lmc_jax.robot import nominal

    cfg = _lqr_config()
    raw = lqr_raw(cfg)
    path = str(tmp_path / "clip.gif")
    clip = render.render_clip(path, [("lqr", cfg, raw), ("lqr", cfg, raw)], nominal("satyrr"),
                              size=(64, 48), fps=25)
    im, n = _gif(path)
    assert n == clip.frames == 6  # 0.2 s = 20 ticks of 10 ms, a frame every 4: ticks 0..20
    assert im.size == (128, 48) == (clip.width, clip.height)
    assert im.info["duration"] == 40 and clip.fps == 25
    frame = np.asarray(im.convert("RGB"))
    assert frame.std() > 5  # something was drawn
    assert np.array_equal(frame[:, :64], frame[:, 64:])  # one controller, one trial: twins
    assert clip.fell == (False, False)


def test_frames_follow_the_robot_and_show_the_time(tmp_path):
    _need_gl()
    from hybrid_lmc_jax.evaluation.mujoco_engine import lqr_raw
    from hybrid_lmc_jax.robot import nominal

    cfg = _lqr_config(episode_time=0.4)
    path = str(tmp_path / "clip.gif")
    render.render_clip(path, [("lqr", cfg, lqr_raw(cfg))], nominal("satyrr"), size=(96, 72),
                       fps=5)
    im, n = _gif(path)
    assert n == 3 and im.info["duration"] == 200  # ticks 0, 20, 40
    first = np.asarray(im.convert("RGB"))
    im.seek(2)
    assert not np.array_equal(first, np.asarray(im.convert("RGB")))


def test_the_trace_is_trial_0_of_the_mujoco_engine_evaluation():
    from hybrid_lmc_jax.evaluation.mujoco_engine import env_for, evaluate_mujoco, lqr_raw
    from hybrid_lmc_jax.robot import get_case

    cfg = _lqr_config(episode_time=0.5)
    raw, params = lqr_raw(cfg), get_case("case2", "satyrr")
    res = evaluate_mujoco(cfg, raw, [params], trials=3, seed=4, record=True)
    n = env_for(cfg).episode_steps
    tr = render.record_trace("lqr", env_for(cfg).robot, cfg, raw, params,
                             render.trial_draws(cfg, 4, n), n)
    assert len(tr.x) == n + 1 and not tr.fell
    assert np.allclose(tr.x[1:], res.traj["x"][0, 0]) and np.allclose(tr.x_des[1:],
                                                                     res.traj["x_des"][0, 0])


def test_gif_writer_counts_its_frames(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (20, 30, 3), dtype=np.uint8) for _ in range(7)]
    path = str(tmp_path / "x.gif")
    assert render.write_gif(path, iter(frames), 40) == 7
    im, n = _gif(path)
    assert n == 7 and im.size == (30, 20)


@pytest.mark.skipif(not HAS_AV, reason="PyAV not installed")
def test_mp4_writer_with_pyav(tmp_path):
    import av

    frames = [np.full((36, 50, 3), 20 * i, np.uint8) for i in range(5)]
    path = str(tmp_path / "x.mp4")
    assert render.write_mp4(path, iter(frames), 40) == 5
    with av.open(path) as f:
        s = f.streams.video[0]
        assert (s.width, s.height) == (50, 36)
        assert sum(1 for _ in f.decode(s)) == 5


def test_the_pretrained_policy_beside_the_lqr_as_train_renders_it(tmp_path):
    _need_gl()
    from hybrid_lmc_jax.export import resolve_policy_path

    path = str(tmp_path / "clip.gif")
    clip = render.policy_clip(resolve_policy_path("pretrained"), path, size=(48, 36), fps=5)
    im, n = _gif(path)
    assert clip.frames == 51  # 10 s, a frame every 20 ticks
    # Pillow merges a frame equal to the one before it into that one's duration (at this
    # size the caption may be cut off): the file plays 51 frames' time in at most 51
    assert n <= 51 and _total_ms(im) == 51 * 200
    assert im.size == (96, 36)


# ----------------------------------------------------------------------------- the CLI


def test_eval_video_compare_lqr_writes_a_two_panel_clip(tmp_path, capsys):
    _need_gl()
    path = tmp_path / "clip.gif"
    code, out, err = _run(["eval", "--policy", "pretrained", "--engine", "mujoco", "--trials",
                           "1", "--episode-time", "0.2", "--video", path, "--compare", "lqr",
                           "--video-size", "80,60"], capsys)
    assert code == 0, err
    assert f"wrote {path} (6 frames, 160x60, 25 fps" in out
    im, n = _gif(path)
    assert n == 6 and im.size == (160, 60)


BAD = [
    (["--video", "{d}/missing/clip.gif"], "does not exist"),
    (["--video", "{d}"], "is a directory"),
    (["--video", "{d}/clip.avi"], "a clip is .gif or .mp4, not .avi"),
    (["--video", "{d}/clip"], "a clip is .gif or .mp4"),
    (["--compare", "lqr"], "give --video OUT.gif too"),
    (["--video", "{d}/clip.gif", "--video-size", "0,10"], "--video-size must be"),
    (["--video", "{d}/clip.gif", "--video-size", "64.5,48"], "--video-size must be"),
    (["--video", "{d}/clip.gif", "--video-fps", "0"], "--video-fps must be"),
    (["--video", "{d}/clip.gif", "--compare", "pid"], "invalid choice"),
]


@pytest.mark.parametrize("extra,says", BAD)
def test_bad_video_options_fail_before_any_rollout(tmp_path, capsys, monkeypatch, extra, says):
    def no_rollout(*a, **k):
        raise AssertionError("a rollout started")

    monkeypatch.setattr(run_eval, "_setups", no_rollout)
    args = ["eval", "--policy", "pretrained"] + [a.format(d=tmp_path) for a in extra]
    code, out, err = _run(args, capsys)
    assert code == 2
    assert says in err and len(err.strip().splitlines()) == 1, err
    assert not any(p.name.startswith("clip") for p in tmp_path.iterdir())


def test_compare_lqr_needs_a_policy(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(run_eval, "_setups", lambda *a, **k: pytest.fail("a rollout started"))
    code, _, err = _run(["eval", "--method", "lqr", "--video", tmp_path / "c.gif",
                         "--compare", "lqr"], capsys)
    assert code == 2 and "give --policy NPZ" in err and len(err.strip().splitlines()) == 1


@pytest.mark.skipif(HAS_AV, reason="PyAV installed: .mp4 works")
def test_mp4_without_pyav_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(run_eval, "_setups", lambda *a, **k: pytest.fail("a rollout started"))
    code, _, err = _run(["eval", "--policy", "pretrained", "--video", tmp_path / "c.mp4"],
                        capsys)
    assert code == 2 and "needs PyAV (pip install av)" in err
    assert len(err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- no GL


def test_rendering_turned_off_names_mujoco_gl(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "disable")
    monkeypatch.setattr(run_eval, "_setups", lambda *a, **k: pytest.fail("a rollout started"))
    code, _, err = _run(["eval", "--policy", "pretrained", "--video", tmp_path / "c.gif"],
                        capsys)
    assert code == 2 and "MUJOCO_GL=disable" in err and len(err.strip().splitlines()) == 1


def test_no_working_backend_is_one_line_naming_mujoco_gl(monkeypatch):
    def broken(name):
        raise OSError(f"cannot open the {name} library\n(details)")

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render, "_probe", broken)
    with pytest.raises(render.RenderError) as e:
        render.gl_backend()
    msg = str(e.value)
    assert "\n" not in msg and "set MUJOCO_GL" in msg
    assert "egl: cannot open the egl library" in msg and "osmesa:" in msg


def test_an_explicit_backend_is_the_only_one_tried(monkeypatch):
    tried = []
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(render, "_probe", lambda name: tried.append(name) or object)
    assert render.gl_backend() == ("osmesa", object) and tried == ["osmesa"]


def test_egl_is_the_default_where_it_works(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render, "_probe", lambda name: object)
    assert render.gl_backend()[0] == "egl"


# ----------------------------------------------------------------------------- curves


def _records():
    return [{"env_steps": s, "eval_return": r, "eval_rmse_position": e}
            for s, r, e in ((1000, 10.0, 0.3), (2000, 20.0, 0.2), (3000, 30.0, 0.1))]


def _dashed(ax):
    return [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]


def test_learning_curve_carries_the_lqr_as_a_dashed_line(tmp_path):
    ys = ("eval_return", "eval_rmse_position")
    base = [{"eval_return": 25.0, "eval_rmse_position": 0.15}]
    fig = learning_curve_figure(_records(), ys=ys, baseline=base)
    for ax, y in zip(fig.axes, ys, strict=True):
        (line,) = _dashed(ax)
        assert np.allclose(line.get_ydata(), base[0][y])
        assert "LQR (same trials)" in ax.get_legend_handles_labels()[1]
    out = plot_learning_curve(_records(), tmp_path / "c.png", ys=ys, baseline=base)
    assert os.path.getsize(out) > 0


def test_grouped_curves_get_one_lqr_line_per_run_in_its_colour():
    recs = [{**r, "run": g, "eval_return": r["eval_return"] + k}
            for k, g in enumerate(("a", "b")) for r in _records()]
    base = [{"run": "a", "eval_return": 5.0}, {"run": "b", "eval_return": 6.0}]
    (ax,) = learning_curve_figure(recs, ys="eval_return", group="run", baseline=base).axes
    solid = {ln.get_label(): ln.get_color() for ln in ax.get_lines()
             if ln.get_linestyle() == "-"}
    dashed = _dashed(ax)
    assert [ln.get_ydata()[0] for ln in dashed] == [5.0, 6.0]
    assert [ln.get_color() for ln in dashed] == [solid["a"], solid["b"]]


def test_no_baseline_draws_no_dashed_line():
    (ax,) = learning_curve_figure(_records(), ys="eval_return").axes
    assert not _dashed(ax) and ax.get_legend() is None


@pytest.mark.slow
def test_lqr_baseline_is_bench_lqr_evaluation_on_the_same_trials():
    from hybrid_lmc_jax.bench import lqr_evaluations
    from hybrid_lmc_jax.envs import EnvConfig
    from hybrid_lmc_jax.training.logs import lqr_baseline
    from hybrid_lmc_jax.training.loop import make_runs
    from hybrid_lmc_jax.training.presets import preset

    cfg = preset("fast", method="sac_lqr", env=EnvConfig(task="balance", episode_time=0.3),
                 num_envs=4, total_steps=400, batch_size=16, buffer_size=1000, eval_trials=3)
    runs = make_runs(cfg, 2)
    got = lqr_baseline(cfg, runs)
    want = lqr_evaluations(cfg, runs)
    assert [g["run"] for g in got] == [r.name for r in runs]
    for g, w in zip(got, want, strict=True):
        for k in ("eval_return", "eval_rmse_position", "eval_fell"):
            assert g[k] == pytest.approx(w[k], rel=1e-5, abs=1e-7), k

"""Policy export (hybrid_lmc_jax.export): exact round trips for every kind of method, a file
that numpy reads without pickle, one-line errors for every kind of bad file, atomic writes,
and the observation-layout check."""

import dataclasses
import io
import json
import os
import zipfile

import jax
import numpy as np
import pytest

from hybrid_lmc_jax import deploy, export
from hybrid_lmc_jax.agents import (
    DDPGConfig,
    SACConfig,
    ddpg_init,
    ensemble_init,
    sac_init,
)
from hybrid_lmc_jax.agents.policy import PolicySpec
from hybrid_lmc_jax.envs import EnvConfig, ParamRanges, SatyrrEnv
from hybrid_lmc_jax.methods import METHODS
from hybrid_lmc_jax.robot import PhysicalParams, SimOptions
from hybrid_lmc_jax.training import checkpoint

SAC = SACConfig(hidden=(32, 32))
DDPG = DDPGConfig(hidden=(32, 32))


@pytest.fixture(scope="module")
def params():
    """Untrained stacked actors from sac_init / ddpg_init members (one jit: the critics are
    dead code): SAC M = 3, one of its members alone, DDPG M = 1, SAC M = 2 on 6 inputs."""

    def init(key):
        k1, k2, k3 = jax.random.split(key, 3)
        sac = lambda n: lambda k: sac_init(SAC, k, n, 1)  # noqa: E731
        return {"sac3": ensemble_init(sac(15), k1, 3).actor_params,
                "ddpg1": ensemble_init(lambda k: ddpg_init(DDPG, k, 15, 1), k2, 1).actor_params,
                "sac2_6": ensemble_init(sac(6), k3, 2).actor_params}

    p = jax.jit(init)(jax.random.PRNGKey(1))
    return {**p, "sac1": jax.tree.map(lambda x: x[1:2], p["sac3"])}


CASES = {  # method -> (params key, env config)
    "hybrid_lmc": ("sac3", EnvConfig(randomize=ParamRanges(), task="human")),
    "sac": ("sac1", EnvConfig(lqr_in_loop=False, action_scale=2.0,
                              sim=SimOptions(wheel_torque_limit=6.0))),
    "ddpg_lqr": ("ddpg1", EnvConfig(params=PhysicalParams(mass=8.05, com=0.12))),
    "bcf": ("sac3", EnvConfig(lqr_in_loop=False, lqr_gains=(-90.0, -300.0, -35.0, -30.0))),
    "lqr": (None, EnvConfig(control_dt=0.004)),
}


def _spec(name: str, cfg: EnvConfig) -> PolicySpec:
    return PolicySpec(METHODS[name], SAC, DDPG, action_scale=cfg.action_scale,
                      sigma_h2=0.3 if name == "bcf" else 0.4)


@pytest.fixture(scope="module")
def good(tmp_path_factory, params):
    """A Hybrid LMC export (M = 3) to corrupt in the error tests."""
    path = tmp_path_factory.mktemp("good") / "policy.npz"
    cfg = CASES["hybrid_lmc"][1]
    export.export_policy(path, _spec("hybrid_lmc", cfg), params["sac3"], cfg)
    return path


@pytest.mark.parametrize("name", list(CASES))
def test_round_trip_is_exact(name, params, tmp_path):
    pkey, cfg = CASES[name]
    spec, p = _spec(name, cfg), (params[pkey] if pkey else None)
    train_cfg = {"method": name, "lr": 1e-3, "hidden": [32, 32], "seed": 7}
    path = export.export_policy(tmp_path / f"{name}.npz", spec, p, cfg, train_cfg, n_golden=5)
    lp = export.load_policy(path)
    assert lp.spec == spec and lp.env_config == cfg and lp.train_config == train_cfg
    got = jax.tree_util.tree_flatten_with_path(lp.actor_params)
    if p is None:
        assert lp.actor_params == {"params": {}} and lp.members == 0
    else:
        want = jax.tree_util.tree_flatten_with_path(p)
        assert [k for k, _ in got[0]] == [k for k, _ in want[0]]
        for (_, a), (_, b) in zip(got[0], want[0], strict=True):
            assert a.dtype == b.dtype and np.array_equal(np.asarray(a), np.asarray(b))
        assert lp.members == np.asarray(p["params"]["Dense_0"]["kernel"]).shape[0]
    assert lp.golden["obs"].shape == (5, 15) and lp.golden["action"].shape == (5, 1)
    # the JAX policy of the loaded file reproduces its own golden actions
    fn = lp.policy_fn()
    for o, t, a in zip(lp.golden["obs"], lp.golden["tau_lqr"], lp.golden["action"], strict=True):
        np.testing.assert_allclose(fn(lp.actor_params, o, t, jax.random.PRNGKey(0)), a, atol=1e-6)
    if name == "lqr":
        assert np.all(lp.golden["action"] == 0)
    else:
        assert np.std(lp.golden["action"]) > 1e-3  # the golden vectors exercise the network


def test_npz_has_the_documented_keys_and_needs_no_pickle(good):
    with np.load(good, allow_pickle=False) as z:
        raw = {k: z[k] for k in z.files}
    layers = {f"actor/Dense_{i}/{p}" for i in range(3) for p in ("kernel", "bias")}
    assert set(raw) == (set(deploy.REQUIRED_KEYS) | set(deploy.OPTIONAL_KEYS) | layers
                        | {"sac_config", "ddpg_config"})
    assert str(raw["plant"]) == "satyrr"
    assert all(a.dtype != object for a in raw.values())
    assert str(raw["format"]) == "hybrid_lmc_jax.policy/1" and raw["format"].ndim == 0
    assert str(raw["actor_kind"]) == "gaussian" and int(raw["members"]) == 3
    assert raw["actor/Dense_0/kernel"].shape == (3, 15, 32)
    assert raw["actor/Dense_2/bias"].shape == (3, 2)  # mu | log_std
    assert list(raw["hidden"]) == [32, 32] and raw["obs_index"].dtype == np.int32
    np.testing.assert_array_equal(raw["obs_mean"], np.zeros(15))
    np.testing.assert_array_equal(raw["obs_std"], np.ones(15))
    np.testing.assert_array_equal(raw["lqr_K"], [-100.0, -315.0, -40.0, -40.0])
    # the env's gains are float32 (control.default_gains): stored as the env uses them
    np.testing.assert_array_equal(raw["pd_gains"], np.float32([1.0, 0.2, 5000.0, 285.0]))
    assert json.loads(str(raw["env_config"]))["randomize"]["mass"] == [3.0, 15.0]
    assert float(raw["wheel_torque_limit"]) == 8.0 and float(raw["physics_dt"]) == 0.002


def _rewrite(src, dst, drop=(), **replace):
    with np.load(src, allow_pickle=False) as z:
        raw = {k: z[k] for k in z.files if k not in drop}
    raw.update(replace)
    np.savez(dst, **raw)
    return dst


def _bad_files(good, d):
    data = good.read_bytes()
    (d / "truncated.npz").write_bytes(data[: len(data) // 2])
    (d / "random.npz").write_bytes(np.random.default_rng(0).bytes(4096))
    flipped = bytearray(data)
    flipped[len(data) // 3: len(data) // 3 + 64] = bytes(64)  # inside a stored member
    (d / "flipped.npz").write_bytes(bytes(flipped))
    buf = io.BytesIO()
    np.savez(buf, format=np.array(["x", None], dtype=object))
    (d / "pickle.npz").write_bytes(buf.getvalue())
    with np.load(good) as z:
        k = z["actor/Dense_1/kernel"]
    return {
        "missing.npz": "no such policy file",
        "truncated.npz": "truncated or corrupted",
        "random.npz": "not an npz (zip) archive",
        "flipped.npz": "corrupted",
        "pickle.npz": "needs pickle",
        "nokey.npz": (_rewrite(good, d / "nokey.npz", drop=("lqr_K",)), "missing key 'lqr_K'"),
        "noformat.npz": (_rewrite(good, d / "noformat.npz", drop=("format",)), "no 'format'"),
        "format.npz": (_rewrite(good, d / "format.npz", format=np.array("other/2")), "format"),
        "members.npz": (_rewrite(good, d / "members.npz", **{"actor/Dense_1/kernel": k[:2]}),
                        "member axes inconsistent"),
        "index.npz": (_rewrite(good, d / "index.npz",
                               obs_index=np.arange(15, dtype=np.int32)[::-1].copy()),
                      "does not match observation mask 'full'"),
        "method.npz": (_rewrite(good, d / "method.npz", method=np.array("ppo")), "unknown method"),
    }


def test_bad_files_give_one_line_value_errors_naming_the_file(good, tmp_path):
    for name, expect in _bad_files(good, tmp_path).items():
        msg = expect[1] if isinstance(expect, tuple) else expect
        path = tmp_path / name
        with pytest.raises(ValueError) as e:
            export.load_policy(path)
        text = str(e.value)
        assert "\n" not in text and text.startswith(str(path)), text
        assert msg in text, (name, text)
    assert zipfile.is_zipfile(good)  # the source file itself was never touched
    export.load_policy(good)


def test_export_is_atomic(good, tmp_path, params, monkeypatch):
    path = tmp_path / "p.npz"
    path.write_bytes(good.read_bytes())
    before = path.read_bytes()
    real_fdopen = os.fdopen

    class HalfThenFull:  # writes half of the bytes, then the disk is full
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()
            return False

        def write(self, data):
            self.f.write(data[: len(data) // 2])
            self.f.flush()
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint.os, "fdopen", lambda fd, mode: HalfThenFull(real_fdopen(fd, mode)))
    spec = _spec("bcf", CASES["bcf"][1])
    with pytest.raises(OSError, match="No space left"):
        export.export_policy(path, spec, params["sac3"], CASES["bcf"][1])
    monkeypatch.undo()
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["p.npz"]
    assert export.load_policy(path).spec.method.name == "hybrid_lmc"
    export.export_policy(path, spec, params["sac3"], CASES["bcf"][1])  # a clean write replaces it
    assert export.load_policy(path).spec.method.name == "bcf"


def test_check_layout(good, params, tmp_path):
    lp = export.load_policy(good)
    export.check_layout(lp, "full")
    export.check_layout(lp, SatyrrEnv(EnvConfig()))
    with pytest.raises(ValueError) as e:
        export.check_layout(lp, EnvConfig(obs_mask="no_history"))
    assert str(e.value) == ("observation layout mismatch: policy expects mask full (15 entries), "
                            "env has no_history (9 entries)")
    # an ablation export keeps its mask, its index and a 6-input first layer
    cfg = EnvConfig(obs_mask="no_both")
    p6 = params["sac2_6"]
    lp6 = export.load_policy(export.export_policy(tmp_path / "p6.npz", _spec("hybrid_lmc", cfg),
                                                  p6, cfg))
    assert lp6.obs_index.tolist() == [0, 1, 2, 3, 7, 8] and lp6.golden["obs"].shape[1] == 6
    with pytest.raises(ValueError, match="policy expects mask no_both .6 entries., env has full"):
        export.check_layout(lp6, "full")


def test_export_rejects_inconsistent_inputs(params, tmp_path):
    cfg = EnvConfig()
    with pytest.raises(ValueError, match="action_scale"):
        export.export_policy(tmp_path / "a.npz", _spec("sac_lqr", EnvConfig(action_scale=2.0)),
                             params["sac1"], cfg)
    with pytest.raises(ValueError, match="obs_dim 9"):
        export.export_policy(tmp_path / "b.npz", _spec("sac_lqr", cfg), params["sac1"],
                             EnvConfig(obs_mask="no_history"))
    with pytest.raises(ValueError, match="obs_mean / obs_std"):
        export.export_policy(tmp_path / "c.npz", _spec("sac_lqr", cfg), params["sac1"], cfg,
                             obs_std=np.zeros(15))
    assert not os.listdir(tmp_path)


def test_pretrained_resolution(monkeypatch, tmp_path, good):
    assert export.resolve_policy_path("some/file.npz") == "some/file.npz"
    assert export.pretrained_path().endswith(os.path.join("assets", "pretrained_hybrid_lmc.npz"))
    monkeypatch.setattr(export, "pretrained_path", lambda: str(tmp_path / "absent.npz"))
    with pytest.raises(ValueError, match="^no pretrained policy shipped in this install$"):
        export.load_policy("pretrained")
    monkeypatch.setattr(export, "pretrained_path", lambda: str(good))
    assert export.load_policy("pretrained").spec.method.name == "hybrid_lmc"


def test_prior_scale_round_trips_and_moves_the_fused_action(params, tmp_path):
    """TrainConfig.prior_units="torque_limit": mu_H = tau_LQR / 8 N m instead of / 1 N m.
    The file keeps u, the JAX policy and the numpy controller agree on it, and it changes
    the executed action (so the two readings of eq. (3)'s prior are not the same file)."""
    cfg = CASES["hybrid_lmc"][1]
    base = _spec("hybrid_lmc", cfg)
    spec = dataclasses.replace(base, prior_scale=cfg.sim.wheel_torque_limit)
    assert spec.prior_units == 8.0 and base.prior_units == cfg.action_scale
    path = export.export_policy(tmp_path / "u8.npz", spec, params["sac3"], cfg, n_golden=8)
    lp = export.load_policy(path)
    assert lp.spec == spec
    ctl = deploy.Controller.load(path)
    assert ctl.prior_scale == 8.0
    n, err = deploy.selftest(ctl)
    assert n == 8 and err < deploy.SELFTEST_TOL
    fn_u8, fn_u1 = lp.policy_fn(), export.load_policy(
        export.export_policy(tmp_path / "u1.npz", base, params["sac3"], cfg)).policy_fn()
    o, t = lp.golden["obs"], lp.golden["tau_lqr"]
    k = jax.random.PRNGKey(0)
    a8 = np.stack([fn_u8(lp.actor_params, oi, ti, k) for oi, ti in zip(o, t, strict=True)])
    a1 = np.stack([fn_u1(lp.actor_params, oi, ti, k) for oi, ti in zip(o, t, strict=True)])
    assert np.max(np.abs(a8 - a1)) > 1e-3


def test_a_file_without_prior_scale_reads_as_the_action_units(good, tmp_path):
    """Files exported before prior_scale existed: u = action_scale, as they were trained."""
    old = _rewrite(good, tmp_path / "old.npz", drop=("prior_scale",))
    lp = export.load_policy(old)
    assert lp.spec.prior_scale is None and lp.spec == export.load_policy(good).spec
    n, err = deploy.selftest(deploy.Controller.load(old))
    assert n > 0 and err < deploy.SELFTEST_TOL

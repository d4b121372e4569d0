"""Section 4, ``peer``: brax's ``sac.train`` against our ``sac`` (M = 1) on the same env,
the same number of envs and the same evaluation (brax's evaluator is swapped for ours while
it runs: brax's policy MLP converted to our actor layout): the time each needs to the best
evaluation return both reach. brax's trainers are imported where they run (they pull in
orbax; no other section needs them).

One run's ratio is noisy: four runs on one H200 at two commits with the same programs read
1.22-1.67 x, with both trainers at the same rates each time; ours' compile (19-27 s a
process) and the target return (the smaller best, 1,596-1,688) moved
(experiments/results/gpu_h200/update_metrics_6fd12ca/)."""

from __future__ import annotations

import contextlib
import functools
import gc
import math
import time
import traceback

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax.agents.sac import sac_act
from hybrid_lmc_jax.bench.plan import Plan, config_record, train_config
from hybrid_lmc_jax.bench.time_to_target import train_curve
from hybrid_lmc_jax.bench.timing import Budget, err, fetch, log
from hybrid_lmc_jax.brax_compat import ensure_brax_trainers_run
from hybrid_lmc_jax.training import loop
from hybrid_lmc_jax.training.selection import eval_summary
from hybrid_lmc_jax.training.trainer import env_for


@contextlib.contextmanager
def _brax_evaluator(factory):
    """Swap ``brax.training.acting.Evaluator`` (which brax's SAC looks up when it starts)
    for ``factory`` during the block."""
    from brax.training import acting

    orig = acting.Evaluator
    acting.Evaluator = factory
    try:
        yield
    finally:
        acting.Evaluator = orig


def brax_actor_as_ours(brax_policy_params, template):
    """brax's SAC policy MLP (``hidden_i`` Dense layers, output [loc | scale]) as our
    GaussianActor parameters (``Dense_i``, output [mu | log_std]) shaped like ``template``
    (leading run/member axes). The deterministic policies tanh(loc) and tanh(mu) are then
    the same function (checked by :func:`check_brax_conversion`); the std parts differ in
    meaning and are never used by a deterministic evaluation."""
    src = brax_policy_params["params"]
    dst = template["params"]
    if sorted(dst) != [f"Dense_{i}" for i in range(len(src))] or len(src) != len(dst):
        raise ValueError(f"brax policy layers {sorted(src)} do not match ours {sorted(dst)}")
    def like(x, t):
        x = jnp.reshape(jnp.asarray(x, t.dtype), t.shape)
        return jax.device_put(x, t.sharding) if hasattr(t, "sharding") else x

    out = {"params": {f"Dense_{i}": {k: like(src[f"hidden_{i}"][k], dst[f"Dense_{i}"][k])
                                     for k in ("kernel", "bias")}
                      for i in range(len(dst))}}
    if jax.tree_util.tree_structure(out) != jax.tree_util.tree_structure(template):
        raise ValueError("converted brax policy does not have our actor's structure")
    return out


def check_brax_conversion(eval_policy_fn, params, ours, sac_cfg, obs_dim: int) -> float:
    """max |brax's deterministic action - ours| on random observations (must be ~0)."""
    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(7), (64, obs_dim))
    key = jax.random.PRNGKey(0)
    a = eval_policy_fn(params)(obs, key)[0]
    b = sac_act(sac_cfg, _single_actor(ours), obs, key, deterministic=True)
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


def _single_actor(tree):
    """Actor parameters without their leading run/member axes (all of size 1)."""
    return {"params": {name: {"kernel": layer["kernel"].reshape(layer["kernel"].shape[-2:]),
                              "bias": layer["bias"].reshape(layer["bias"].shape[-1:])}
                       for name, layer in tree["params"].items()}}


class _OurEvaluator:
    """Stands in for brax's Evaluator while brax's SAC runs: brax's policy, converted to our
    actor layout, goes through our Program's compiled evaluation (the same trials as our
    runs). Its time is summed in ``elapsed`` so it can be taken out of brax's wall clock."""

    last: _OurEvaluator | None = None

    def __init__(self, evaluate_ours, template, sac_cfg, obs_dim, eval_env, eval_policy_fn,
                 num_eval_envs=None, episode_length=None, action_repeat=1, key=None):
        del eval_env, num_eval_envs, episode_length, action_repeat, key
        self._evaluate, self._template = evaluate_ours, template
        self._policy_fn, self._sac, self._obs_dim = eval_policy_fn, sac_cfg, obs_dim
        self.elapsed, self.conversion_error = 0.0, None
        _OurEvaluator.last = self

    def run_evaluation(self, policy_params, training_metrics, aggregate_episodes=True):
        t = time.perf_counter()
        ours = brax_actor_as_ours(policy_params[1], self._template)
        if self.conversion_error is None:
            self.conversion_error = check_brax_conversion(self._policy_fn, policy_params, ours,
                                                          self._sac, self._obs_dim)
            if not self.conversion_error < 1e-4:
                raise RuntimeError(f"brax policy converted to ours differs by "
                                   f"{self.conversion_error:g}")
        rec = self._evaluate(ours)
        self.elapsed += time.perf_counter() - t
        return {"eval/episode_reward": rec["eval_return"],
                "eval/rmse_position": rec["eval_rmse_position"],
                "eval/fell": rec["eval_fell"], **dict(training_metrics)}


class _BudgetSpent(Exception):
    """Raised from brax's progress_fn when the section budget is spent."""


def run_brax_sac(cfg, steps: int, num_evals: int, evaluate_ours, template,
                 devices: int = 1, budget: Budget | None = None) -> dict:
    """brax's SAC on our ``sac`` env, hyperparameters matched where its API allows;
    ``evaluate_ours(actor_params) -> eval record`` evaluates its policy. When ``budget``
    is spent at one of brax's evaluations, its run stops there and the curve so far is
    returned with ``stopped_by = "section budget"``."""
    ensure_brax_trainers_run()
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as brax_sac

    env = env_for(cfg)
    gups = cfg.grad_steps / cfg.collect_steps
    unmatched = [
        f"temperature learning rate: brax fixes 3e-4 (ours {cfg.sac.lr:g})",
        "target entropy: brax -0.5 x act_dim (ours -act_dim)",
        "policy std: brax softplus(.) + 0.001 (ours exp of log_std clipped to [-5, 2])",
        "update order: brax temperature, critic, actor (ours critic, actor, temperature)",
        "kernel init: brax lecun_uniform (ours flax's default lecun_normal)",
        f"collection: brax 1 tick per env per training step (ours {cfg.collect_steps} ticks "
        "per iteration); the update-to-data ratio is matched through grad_updates_per_step",
        f"devices: brax pmaps over the local devices; limited to {devices} "
        "(max_devices_per_host)",
        "evaluation: brax's Evaluator is replaced by ours (the same trials) while it runs",
    ]
    if abs(gups - round(gups)) > 1e-9 or round(gups) < 1:
        unmatched.append(f"grad_updates_per_step {gups:g} is not a whole number: rounded")
    gups = max(1, int(round(gups)))
    min_replay = cfg.warmup_steps
    if min_replay >= steps:
        min_replay = steps // 2
        unmatched.append(f"min_replay_size lowered to {min_replay} (< num_timesteps)")
    kw = dict(num_timesteps=int(steps), episode_length=env.episode_steps,
              num_envs=cfg.num_envs, num_eval_envs=cfg.eval_trials, learning_rate=cfg.sac.lr,
              discounting=cfg.sac.gamma, seed=cfg.seed, batch_size=cfg.batch_size,
              num_evals=int(num_evals), normalize_observations=False,
              reward_scaling=cfg.sac.reward_scale, tau=1.0 - cfg.sac.polyak,
              min_replay_size=int(min_replay), max_replay_size=cfg.buffer_size,
              grad_updates_per_step=gups, deterministic_eval=True,
              max_devices_per_host=devices)
    curve: list[dict] = []
    _OurEvaluator.last = None
    factory = functools.partial(_OurEvaluator, evaluate_ours, template, cfg.sac,
                                env.observation_size)
    t0 = time.monotonic()

    def progress(step, metrics):
        ev = _OurEvaluator.last
        wall = time.monotonic() - t0 - (ev.elapsed if ev else 0.0)
        p = {"env_steps": int(step), "wall_s": wall,
             "eval_return": float(metrics["eval/episode_reward"]),
             "eval_rmse_position": float(metrics.get("eval/rmse_position", float("nan"))),
             "eval_fell": float(metrics.get("eval/fell", float("nan")))}
        curve.append(p)
        log(f"4 peer: brax {p['env_steps']:,} env steps, {wall:.1f} s, return "
            f"{p['eval_return']:.2f}")
        if budget is not None and budget.left <= 0 and step < steps:
            raise _BudgetSpent

    stopped_by = None
    with _brax_evaluator(factory):
        try:
            brax_sac.train(environment=env, progress_fn=progress,
                           network_factory=functools.partial(
                               sac_networks.make_sac_networks,
                               hidden_layer_sizes=tuple(cfg.sac.hidden)), **kw)
        except _BudgetSpent:
            stopped_by = "section budget"
            log(f"4 peer: brax stopped by the section budget at "
                f"{curve[-1]['env_steps']:,} of {steps:,} env steps")
    ev = _OurEvaluator.last
    return {"curve": curve, "kwargs": dict(kw), "unmatched": unmatched,
            "stopped_by": stopped_by,
            "total_s": time.monotonic() - t0, "eval_s": ev.elapsed if ev else None,
            "conversion_error": ev.conversion_error if ev else None}


def first_reach(curve: list[dict], target: float, key: str = "eval_return") -> dict | None:
    """The first point of ``curve`` whose ``key`` is >= target (None if none)."""
    for p in curve:
        v = p.get(key)
        if v is not None and math.isfinite(v) and v >= target:
            return p
    return None


def trained(curve: list[dict]) -> list[dict]:
    """The evaluations after some training (env steps > 0): an untrained policy's return
    is no time to a return."""
    return [p for p in curve if p.get("env_steps", 0) > 0]


def common_return(ours: list[dict], brax: list[dict]):
    """(target, ours' max, brax's max) over trained evaluations; target = the smaller max,
    None when either side has no trained evaluation."""
    o_max, b_max = (max((p["eval_return"] for p in trained(c)), default=None)
                    for c in (ours, brax))
    target = None if o_max is None or b_max is None else min(o_max, b_max)
    return target, o_max, b_max


def no_ratio_reason(ours: list[dict], brax: list[dict], target) -> str | None:
    """Why the section has no brax / ours ratio (None when it has one)."""
    for who, c in (("ours", ours), ("brax", brax)):
        if not trained(c):
            return f"{who} has no evaluation after training (stopped at its first)"
    return None if target is not None else "no common return"


def section_peer(plan: Plan, budget: Budget) -> dict:
    cfg = train_config(plan, "sac")
    runs = loop.make_runs(cfg)
    # ours gets half of what is left, evaluations included (their ~3 s a chunk on the
    # H100 are left out of its training clock), so brax has the other half
    ours = train_curve(cfg, runs, plan.peer_steps, min(plan.peer_seconds, budget.left / 2),
                       Budget(budget.left / 2), None, tag="4 peer: ours ", keep_state=True,
                       devices=plan.devices)
    steps = max(p["env_steps"] for p in ours["curve"])
    ts, eval_c, env = ours.state, ours.evaluate, ours.env
    template = ts.agent.actor_params

    def evaluate_ours(actor_params):
        st = ts.replace(agent=ts.agent.replace(actor_params=actor_params))
        acc = fetch(eval_c(st))
        return eval_summary(jax.tree_util.tree_map(lambda x: x[0], acc), env)

    gc.collect()
    try:
        brax = run_brax_sac(cfg, steps, plan.peer_evals, evaluate_ours, template,
                            plan.devices, budget)
    except Exception as e:  # noqa: BLE001 - keep our curve; the section is "partial"
        log(f"4 peer: brax's SAC failed: {err(e)}")
        brax = {"curve": [], "kwargs": {}, "unmatched": [], "total_s": None, "eval_s": None,
                "stopped_by": None,
                "conversion_error": None, "error": err(e),
                "traceback": traceback.format_exc()[-3000:]}
    ours.state = ours.evaluate = None
    keys = ("env_steps", "wall_s", "wall_no_compile_s", "eval_return", "eval_rmse_position",
            "eval_fell")
    oc = [{k: p[k] for k in keys} for p in ours["curve"]]
    bc = brax["curve"]
    target, o_max, b_max = common_return(oc, bc)
    o_hit, b_hit = (first_reach(trained(c), target) if target is not None else None
                    for c in (oc, bc))
    ratio = (b_hit["wall_s"] / o_hit["wall_s"]) if (o_hit and b_hit and o_hit["wall_s"] > 0) \
        else None
    summary = {"target_return": target, "ours_max_return": o_max, "brax_max_return": b_max,
               "ours_seconds_to_target": o_hit["wall_s"] if o_hit else None,
               "ours_seconds_to_target_no_compile": o_hit["wall_no_compile_s"] if o_hit else None,
               "ours_env_steps_to_target": o_hit["env_steps"] if o_hit else None,
               "brax_seconds_to_target": b_hit["wall_s"] if b_hit else None,
               "brax_env_steps_to_target": b_hit["env_steps"] if b_hit else None,
               "ratio_brax_over_ours": ratio, "ours_compile_s": ours["compile_s"]["training"],
               "ours_chunk_as": ours["compile_s"]["chunk_as"],
               "brax_total_s": brax["total_s"], "brax_eval_s": brax["eval_s"],
               "brax_policy_conversion_error": brax["conversion_error"], "env_steps": steps,
               "brax_stopped_by": brax["stopped_by"],
               "no_ratio_because": no_ratio_reason(oc, bc, target)}
    params = {"config": config_record(cfg), "steps_budget": plan.peer_steps,
              "ours_seconds_budget": plan.peer_seconds, "brax_kwargs": brax["kwargs"],
              "unmatched": brax["unmatched"],
              "clocks": "wall from start, compilation included, evaluation time taken out "
                        "of both; brax runs to the env steps ours reached",
              "evaluation": "both through our sac Program's compiled evaluation (brax's "
                            "policy MLP converted to our actor layout; deterministic "
                            "tanh(mean) is the same function)",
              "target_rule": "target return = min(max ours, max brax) over trained "
                             "evaluations (env steps > 0); time to target = the first "
                             "trained evaluation at or above it"}
    rows = [{"who": "ours", "status": "ok", **p} for p in oc]
    rows += [{"who": "brax", "status": "ok", **p} for p in bc]
    if brax["stopped_by"]:  # the section is "partial": brax did not reach ours' env steps
        rows.append({"who": "brax", "status": f"stopped: {brax['stopped_by']}"})
    if brax.get("error"):
        rows.append({"who": "brax", "status": "error", "error": brax["error"]})
        params["brax_traceback"] = brax["traceback"]
    return {"params": params, "rows": rows, "summary": summary}

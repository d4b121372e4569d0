"""Diagnostic: the credit eq. (6) gives a residual action, and what the critics learn of it.

A SAC member moves its mean along dQ/da, the slope of its critic in the action. This
script measures that slope two ways on Task 2, case 1 (Hybrid LMC's training cell), at
states of the LQR with a constant residual tau_phi = b (``--bias``) on the tables' trials:

1. **The true slope**, by finite differences of the return. From every start tick
   (``STARTS``) of each trial, three branches: the base action b, or b +- delta for the
   first ``hold`` ticks (then b again), to the episode's end; the difference of their
   discounted returns over 2 delta is dQ/da at that state, split into eq. (6)'s three
   terms (tracking, in band, improving). A fourth pair keeps b +- delta for the rest of
   the episode ("persistent"): the slope of the constant policy's value, what a change
   of the bias everywhere would earn. gamma = 0.99 (the paper's) per decision; with
   ``hold`` > 1 (a decision held for that many 10 ms ticks, action repeat) gamma per tick
   is 0.99^(1/hold).
2. **The learned slope**: each member's critic (the min of its twins, as the actor's
   loss takes it) of finished trainings (``--critics``: learning_candidates.py's
   candidates, read from their work directories), d min_i Q_i(s, a) / da at a = 0 on the
   same states, in reward units (divided by the candidate's reward scale), beside the
   true slope under that candidate's tracking weight K (the tracking term is linear in K);
   and on each run's own replay buffer, the spread of Q(s, .) over the action bound, its
   argmax and the member's mean action.
3. **Each member's critic against its own policy** (``--policy-credit``): the critic of
   member m estimates the value of m's own policy (its losses' next action is its own
   sample), so from states of the run's executed policy the true slope is taken with
   branches that follow m's mean action tanh(mu_m) after the push, and compared with the
   critic's slope at (s, tanh(mu_m(s))).

It answers whether eq. (6) at the paper's gamma gives the learner a usable signal
towards the correction, and whether the critics carry it.

    python experiments/action_credit.py [--trials 5] [--bias 0 0.7] [--hold 1 5]
        [--critics alpha_max_0.2 reward_k_1] [--policy-credit alpha_max_0.2]
        [--work-dir DIR] [--steps N] [--seeds N] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402
import learning_candidates as LC  # noqa: E402

from hybrid_lmc_jax.agents.obs_norm import normalize  # noqa: E402
from hybrid_lmc_jax.agents.policy import policy_apply  # noqa: E402
from hybrid_lmc_jax.agents.sac import make_sac_networks  # noqa: E402
from hybrid_lmc_jax.cliutil import UserError  # noqa: E402
from hybrid_lmc_jax.envs import SatyrrEnv  # noqa: E402
from hybrid_lmc_jax.evaluation.plots import save_figure  # noqa: E402
from hybrid_lmc_jax.training import loop  # noqa: E402

TERMS = ("tracking", "in_band", "improving")
GAMMA = 0.99
DELTA = 0.25  # action units (1 N m): large enough to move the indicators' averages
STARTS = tuple(range(50, 551, 25))  # 21 start ticks of the 1,000-tick episode
RUNS_DIR = os.path.join(C.ROOT, "experiments", "results", "cpu_reduced", "learning_candidates",
                        "runs", "learning_candidates")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=5, help="trials (default 5)")
    p.add_argument("--bias", nargs="+", type=float, default=[0.0, 0.7], metavar="B",
                   help="base residuals b (action units; default 0 0.7)")
    p.add_argument("--hold", nargs="+", type=int, default=[1, 5], metavar="N",
                   help="ticks a decision is held (default 1 5)")
    p.add_argument("--critics", nargs="*", default=[], metavar="CANDIDATE",
                   help="learning_candidates.py candidates whose final critics to probe")
    p.add_argument("--policy-credit", default=None, metavar="CANDIDATE",
                   help="also compare members' critics with their own policy's true slope")
    p.add_argument("--policy-runs", type=int, default=2, help="runs for --policy-credit")
    p.add_argument("--policy-members", type=int, default=2, help="members a run")
    p.add_argument("--work-dir", default=RUNS_DIR, help="learning_candidates.py's --work-dir "
                   "(its candidates' work directories' parent; default: the committed CPU runs')")
    p.add_argument("--steps", type=int, default=64000, help="their env steps per run")
    p.add_argument("--seeds", type=int, default=5, help="their seeds")
    p.add_argument("--quick", action="store_true", help="2 trials, 3 start ticks (smoke run)")
    p.add_argument("--out-dir", default=os.path.join(C.ROOT, "experiments", "results"))
    a = p.parse_args(argv)
    if a.trials < 1 or any(h < 1 for h in a.hold) or any(abs(b) > 1 for b in a.bias):
        p.error("--trials and --hold must be >= 1 and every --bias within [-1, 1]")
    for name in a.critics + ([a.policy_credit] if a.policy_credit else []):
        if name not in LC.CANDIDATES:
            p.error(f"--critics: unknown candidate {name!r} (one of {', '.join(LC.CANDIDATES)})")
    return a


def env_of(sz) -> SatyrrEnv:
    cfg = C.train_config("hybrid_lmc", ("velocity",), sz).env
    return SatyrrEnv(dataclasses.replace(cfg, randomize=None))


def constant_action(b, obs, tau_lqr):
    """The constant residual b (action units), whatever the state."""
    del obs, tau_lqr
    return jnp.reshape(b, (1,)).astype(jnp.float32)


@functools.lru_cache(maxsize=8)
def branch_fn(env: SatyrrEnv, hold: int, starts: tuple[int, ...], base=constant_action,
              cont=constant_action):
    """``(keys, phys, base_params, cont_params) -> (rewards, obs)``: episodes under
    ``base(base_params, obs, tau_lqr) -> action``; from each trial's start ticks, branches under
    ``cont`` with +- delta added for the first ``hold`` ticks and, for hold 1, kept to the
    end. Returns the per-tick terms of eq. (6) (branch, trial, start, tick, 3) and the
    starts' observations (trial, start, obs_dim)."""
    T, st = env.episode_steps, jnp.asarray(starts)
    H = T - min(starts)
    branches = [(-DELTA, False), (DELTA, False)] + ([(-DELTA, True), (DELTA, True)]
                                                    if hold == 1 else [])

    def episode(key, phys, pb):
        def tick(s, _):
            return env.step(s, base(pb, s.obs, s.info["tau_lqr"])), s
        return jax.lax.scan(tick, env.reset_with(key, phys), None, length=T)[1]

    def branch(s, pc, d, persist):
        def tick(carry, k):
            s, alive = carry
            a = cont(pc, s.obs, s.info["tau_lqr"]) + jnp.where((k < hold) | persist, d, 0.0)
            s2 = env.step(s, a)
            w = alive * (s.info["t"] < T)
            r = jnp.stack([s2.metrics[f"reward_{n}"] for n in TERMS])
            r = jnp.where(w > 0, r, 0.0)  # after a fall the physics may be NaN
            return (s2, alive * (1.0 - s2.done)), r
        return jax.lax.scan(tick, (s, jnp.float32(1.0)), jnp.arange(H))[1]

    @jax.jit
    def run(keys, phys, pb, pc):
        states = jax.vmap(episode, in_axes=(0, None, None))(keys, phys, pb)
        at = jax.tree_util.tree_map(lambda x: x[:, st], states)
        per = [jax.vmap(jax.vmap(lambda s, d=d, p=p: branch(s, pc, d, p)))(at)
               for d, p in branches]
        return jnp.stack(per), at.obs
    return run


def slopes(rewards: np.ndarray, hold: int, gamma: float = GAMMA) -> dict:
    """Per term: dQ/da per start (trial * start,) from a (-delta, +delta) pair of branches
    (2, trial, start, tick, 3), discounted per tick by gamma^(1/hold)."""
    disc = (gamma ** (1.0 / hold)) ** np.arange(rewards.shape[-2])
    d = (rewards[1] - rewards[0]) / (2 * DELTA)
    per = np.einsum("nsht,h->nst", d, disc).reshape(-1, len(TERMS))
    return {"per_state": per, "mean": per.mean(0), "sd": per.std(0),
            "se": per.std(0) / np.sqrt(len(per))}


def true_credit(env, keys, phys, biases, holds, starts) -> dict:
    out = {}
    for b in biases:
        for h in holds:
            b32 = jnp.float32(b)
            r, obs = jax.device_get(branch_fn(env, h, starts)(keys, phys, b32, b32))
            r = np.asarray(r, np.float64)
            cell = {"one_step": slopes(r[:2], h), "obs": np.asarray(obs)}
            if h == 1:
                cell["persistent"] = slopes(r[2:], 1)
                cell["one_step_undiscounted"] = slopes(r[:2], 1, gamma=1.0)
            out[(b, h)] = cell
            print(f"b = {b:+.2f}, hold {h}: one-step dQ/da by term "
                  + ", ".join(f"{n} {m:+.4f}" for n, m in zip(TERMS, cell['one_step']['mean'],
                                                                  strict=True)))
    return out


GRID = np.linspace(-0.99, 0.99, 41)  # actions at which the critics' Q(s, .) is read
BUFFER_STATES = 4000  # per run, drawn from its replay buffer


def training_of(name: str, a):
    """(config, runs, work dir) of a learning_candidates.py candidate, checked to hold a
    training of that config (UserError otherwise)."""
    cfg = LC.config_of(name, C.size(False, seeds=a.seeds, steps=a.steps))
    work, runs = os.path.join(a.work_dir, name), loop.make_runs(cfg, a.seeds)
    if not (loop.has_training(work) and loop.same_config(work, cfg, runs)):
        raise UserError(f"--critics {name}: no training of {a.seeds} seeds x {a.steps} steps "
                        f"in {work}")
    return cfg, runs, work


def load_training(name: str, a):
    """(config, final TrainState, PolicySpec) of a candidate's training (finished first if it is not)."""
    cfg, runs, work = training_of(name, a)
    res = loop.train_loop(cfg, runs, work, resume=True, progress=False, log=lambda *_: None)
    return cfg, res.state, res.program.trainer.spec


def buffer_obs(st, n: int, seed: int = 0) -> np.ndarray:
    """(runs, n, obs_dim): states drawn from each run's filled replay buffer."""
    obs, size = np.asarray(st.buffer.data.obs), np.broadcast_to(np.asarray(st.buffer.size),
                                                                (st.buffer.data.obs.shape[0],))
    rng = np.random.default_rng(seed)
    return np.stack([o[rng.choice(int(k), min(n, int(k)), replace=False)]
                     for o, k in zip(obs, size, strict=True)])


def probe_members(cfg, st, obs_lqr: np.ndarray, obs_buf: np.ndarray) -> dict:
    """Each member's critic (min of its twins, in reward units) and actor: on the LQR's
    states (every run the same) the slope dQ/da at a = 0; on each run's own buffer states
    the slope at a = 0, the spread of Q(s, .) over the action grid, its argmax and the
    member's mean action tanh(mu). Arrays (runs, members, states)."""
    nets = make_sac_networks(cfg.sac, 1)
    grid = jnp.asarray(GRID, jnp.float32)

    def q(p, o, act):
        return jnp.min(nets.critic.apply(p, o, act), axis=-1) / cfg.sac.reward_scale

    def slope(p, x):
        return jax.vmap(jax.grad(q, argnums=2), in_axes=(None, 0, None))(
            p, x, jnp.zeros((1,), jnp.float32))[:, 0]

    def member(cp, ap, lqr_x, buf_x):
        qg = jax.vmap(lambda g: q(cp, buf_x, jnp.broadcast_to(g, (buf_x.shape[0], 1))))(grid)
        return {"slope_lqr": slope(cp, lqr_x), "slope_buffer": slope(cp, buf_x),
                "q_range": qg.max(0) - qg.min(0), "argmax": grid[jnp.argmax(qg, 0)],
                "mean_action": jnp.tanh(nets.actor.apply(ap, buf_x)[0][:, 0])}

    def one_run(cp, ap, stats, buf_x):
        lqr_x = jnp.asarray(obs_lqr.reshape(-1, obs_lqr.shape[-1]))
        if stats is not None:
            lqr_x, buf_x = normalize(stats, lqr_x), normalize(stats, buf_x)
        return jax.vmap(lambda c, p: member(c, p, lqr_x, buf_x))(cp, ap)
    ag, buf = st.agent, jnp.asarray(obs_buf)
    if st.obs_stats is None:
        out = jax.jit(jax.vmap(lambda c, p, b: one_run(c, p, None, b)))(
            ag.critic_params, ag.actor_params, buf)
    else:
        out = jax.jit(jax.vmap(one_run))(ag.critic_params, ag.actor_params, st.obs_stats, buf)
    return {k: np.asarray(v) for k, v in out.items()}


@functools.lru_cache(maxsize=4)
def trained_policies(spec, sac_cfg):
    """``(fused, member)``, each ``(params, obs, tau_lqr) -> action``: eq. (3)'s executed
    policy as the evaluations run it (deterministic; params: a run's stacked members) and
    one member's mean action tanh(mu_m) alone (params: that member's)."""
    apply, actor = policy_apply(spec), make_sac_networks(sac_cfg, 1).actor

    def fused(params, obs, tau_lqr):
        return apply(params, obs, tau_lqr, jax.random.PRNGKey(0))

    def member(params, obs, tau_lqr):
        del tau_lqr
        return jnp.tanh(actor.apply(params, obs)[0])
    return fused, member


def policy_credit(env, keys, phys, starts, name: str, trained, a) -> list[dict]:
    """Members' critics against the true slope of their own policy: states of run r's
    executed policy (eq. (3), deterministic), branches that follow member m's mean action
    (the policy its critic evaluates: its losses' next action is its own sample) after
    a push of +- delta; member m's critic's slope at (s, tanh(mu_m(s))). ``trained``:
    :func:`load_training`'s (config, state, spec) of candidate ``name``."""
    cfg, st, spec = trained
    fused, member = trained_policies(spec, cfg.sac)
    member_action = jax.jit(jax.vmap(member, in_axes=(None, 0, None)))
    fn = branch_fn(env, 1, starts, fused, member)
    critic = make_sac_networks(cfg.sac, 1).critic

    def critic_slope(cp, o, act):
        def q(x, u):
            return jnp.min(critic.apply(cp, x, u), axis=-1) / cfg.sac.reward_scale
        return jax.vmap(jax.grad(q, argnums=1))(o, act)[:, 0]
    rows = []
    for r in range(min(a.policy_runs, a.seeds)):
        for m in range(min(a.policy_members, spec.method.members)):
            pb = jax.tree_util.tree_map(lambda x, r=r: x[r], st.agent.actor_params)
            pc = jax.tree_util.tree_map(lambda x, m=m: x[m], pb)
            cp = jax.tree_util.tree_map(lambda x, r=r, m=m: x[r, m], st.agent.critic_params)
            rew, obs = jax.device_get(fn(keys, phys, pb, pc))
            rew, o = np.asarray(rew, np.float64), jnp.asarray(obs.reshape(-1, obs.shape[-1]))
            act = member_action(pc, o, None)
            true, pers = slopes(rew[:2], 1), slopes(rew[2:], 1)
            total = true["per_state"].sum(1)
            learned = np.asarray(jax.jit(critic_slope)(cp, o, act))
            rows.append({"run": r, "member": m, "action": float(np.mean(act)),
                         "saturated": float(np.mean(np.abs(np.asarray(act)) > 1 - DELTA)),
                         "true_mean": float(total.mean()),
                         "true_se": float(total.std() / np.sqrt(len(total))),
                         "true_tracking": float(true["mean"][0]),
                         "true_improving": float(true["mean"][2]),
                         "persistent": float(pers["per_state"].sum(1).mean()),
                         "critic_mean": float(learned.mean()),
                         "corr": float(np.corrcoef(learned, total)[0, 1]),
                         "sign_agree": float(np.mean(np.sign(learned) == np.sign(total)))})
            print(f"{name} run {r} member {m}: true dQ/da {rows[-1]['true_mean']:+.3f}, "
                  f"critic {rows[-1]['critic_mean']:+.3f}")
    return rows


def policy_table(name: str, rows: list[dict]) -> str:
    out = [f"Candidate `{name}`: states of each run's executed policy (eq. (3), as "
           "evaluated), the push at the member's own mean action, then that member's "
           "policy (deterministic) to the episode's end.", "",
           "| run, member | member's action: mean (share within delta of the bound) | true "
           "dQ/da: total (tracking; improving) | critic's dQ/da: mean | corr. over states "
           "| same sign | persistent push: true total |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['run']}, {r['member']} | {r['action']:+.3f} ({100 * r['saturated']:.0f} %)"
                   f" | {_pm(r['true_mean'], r['true_se'], 3)} ({r['true_tracking']:+.4f}; "
                   f"{r['true_improving']:+.3f}) | {r['critic_mean']:+.3f} | {r['corr']:+.2f} | "
                   f"{100 * r['sign_agree']:.0f} % | {r['persistent']:+.2f} |")
    return "\n".join(out)


def _pm(m: float, e: float, digits: int = 4) -> str:
    return f"{m:+.{digits}f} ± {e:.{digits}f}"


def true_table(tc: dict) -> str:
    rows = ["| b (N m) | hold | tracking (K = 0.1) | in band | improving | improving's sd per "
            "state | total | tracking at K = 1 | persistent: tracking, improving |",
            "|---|---|---|---|---|---|---|---|---|"]
    for (b, h), c in tc.items():
        o = c["one_step"]
        m, se, sd = o["mean"], o["se"], o["sd"]
        tot = o["per_state"].sum(1)
        pers = c.get("persistent")
        ptxt = (f"{_pm(pers['mean'][0], pers['se'][0], 3)}, {_pm(pers['mean'][2], pers['se'][2], 2)}"
                if pers else "")
        rows.append(f"| {b:+.2f} | {h} | {_pm(m[0], se[0])} | {_pm(m[1], se[1])} | "
                    f"{_pm(m[2], se[2], 3)} | {sd[2]:.2f} | "
                    f"{_pm(tot.mean(), tot.std() / np.sqrt(len(tot)), 3)} | "
                    f"{_pm(10 * m[0], 10 * se[0])} | {ptxt} |")
    return "\n".join(rows)


def critic_row(name: str, cfg, pr: dict, ref: dict) -> dict:
    """A candidate's probe (probe_members) beside the true one-step slope (b = 0, hold 1)
    on the LQR's states under the candidate's K (the tracking term is linear in K)."""
    per = ref["per_state"]
    k = float(cfg.env.reward_k[0])
    true_state = (k / 0.1) * per[:, 0] + per[:, 1] + per[:, 2]
    member_lqr = pr["slope_lqr"].mean(-1)  # (runs, members)

    def corr(x, y):
        return float(np.mean([np.corrcoef(a, b)[0, 1] for a, b in
                              zip(x.reshape(-1, x.shape[-1]), y.reshape(-1, y.shape[-1]),
                                  strict=True)]))
    return {"candidate": name, "reward_k": k, "reward_scale": cfg.sac.reward_scale,
            "true_mean": float(true_state.mean()),
            "true_se": float(true_state.std() / np.sqrt(len(true_state))),
            "true_sd": float(true_state.std()), "true_tracking": float((k / 0.1) * per[:, 0].mean()),
            "lqr_slope": float(member_lqr.mean()),
            "lqr_positive": float((member_lqr > 0).mean()),
            "lqr_state_sd": float(pr["slope_lqr"].std(-1).mean()),
            "buffer_slope": float(pr["slope_buffer"].mean()),
            "buffer_state_sd": float(pr["slope_buffer"].std(-1).mean()),
            "q_range": float(pr["q_range"].mean()),
            "argmax": float(pr["argmax"].mean()), "argmax_sd": float(pr["argmax"].std(-1).mean()),
            "action": float(pr["mean_action"].mean()),
            "action_sd": float(pr["mean_action"].std(-1).mean()),
            "action_vs_argmax": corr(pr["mean_action"], pr["argmax"]),
            "per_member_lqr": member_lqr.tolist()}


def critic_tables(rows: list[dict]) -> str:
    a = ["On the LQR's states (those of section 1, b = 0), beside the true slope under the "
         "candidate's K:", "",
         "| candidate | K | true dQ/da: mean (tracking part) | true: sd over states | "
         "critics' dQ/da: mean | members with mean > 0 | critics: sd over states |",
         "|---|---|---|---|---|---|---|"]
    for r in rows:
        a.append(f"| {r['candidate']} | {r['reward_k']:g} | {_pm(r['true_mean'], r['true_se'], 3)}"
                 f" ({r['true_tracking']:+.3f}) | {r['true_sd']:.2f} | {r['lqr_slope']:+.3f} | "
                 f"{100 * r['lqr_positive']:.0f} % | {r['lqr_state_sd']:.2f} |")
    b = ["", f"On each run's own replay buffer ({BUFFER_STATES} states a run; every member "
         "of every run):", "",
         "| candidate | critics' dQ/da at a = 0: mean (sd over states) | range of Q(s, .) "
         "over a in [-1, 1] | critic's best a: mean (sd over states) | member's mean action "
         "tanh(mu): mean (sd) | corr. of the two over states |", "|---|---|---|---|---|---|"]
    for r in rows:
        b.append(f"| {r['candidate']} | {r['buffer_slope']:+.3f} ({r['buffer_state_sd']:.2f}) | "
                 f"{r['q_range']:.2f} | {r['argmax']:+.3f} ({r['argmax_sd']:.2f}) | "
                 f"{r['action']:+.3f} ({r['action_sd']:.2f}) | {r['action_vs_argmax']:+.2f} |")
    return "\n".join(a + b)


def plot(tc: dict, rows: list[dict], path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    per = tc[next(iter(tc))]["one_step"]["per_state"]
    for i, n in enumerate(TERMS):
        if n != "in_band":
            ax[0].hist(per[:, i], bins=40, alpha=0.6, label=f"{n} (mean {per[:, i].mean():+.3f})")
    ax[0].set(xlabel="dQ/da at one state (reward per N m)", ylabel="states",
              title=f"true one-step slope, b = {next(iter(tc))[0]:+.2f}, gamma {GAMMA}")
    ax[0].legend(fontsize=8)
    for j, r in enumerate(rows):
        ax[1].plot(np.full(len(np.ravel(r["per_member_lqr"])), j), np.ravel(r["per_member_lqr"]), "o",
                   alpha=0.5, color="C0", label="a member's critic" if j == 0 else None)
        ax[1].errorbar(j + 0.2, r["true_mean"], yerr=2 * r["true_se"], fmt="s", color="C3",
                       label="true (± 2 se)" if j == 0 else None)
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_xticks(range(len(rows)), [r["candidate"] for r in rows])
    ax[1].set(ylabel="dQ/da at a = 0, mean over states", title="learned against true slope")
    if rows:
        ax[1].legend(fontsize=8)
    save_figure(fig, path)


def main(argv=None) -> int:
    a = parse_args(argv)
    sz = C.size(a.quick, trials=2 if a.quick else a.trials)
    env = env_of(sz)
    starts = tuple(t for t in STARTS if t <= env.episode_steps // 2)  # a tail to score
    starts = starts[::10] if a.quick else starts
    keys = jax.random.split(jax.random.PRNGKey(123), sz.trials)  # the tables' trial keys
    phys = tuple(x[0] for x in C.case_batch(("case1",), env.config.plant))
    names = list(dict.fromkeys(a.critics + ([a.policy_credit] if a.policy_credit else [])))
    for name in names:  # checked before minutes of rollouts
        if training_of(name, a)[0].normalize_obs and name == a.policy_credit:
            raise UserError(f"--policy-credit {name}: candidates with observation "
                            "normalisation are not supported")
    if a.critics and 1 not in a.hold:
        raise UserError("--critics needs --hold 1 (the critics' one-tick decisions)")
    t0 = time.monotonic()
    tc = true_credit(env, keys, phys, a.bias, a.hold, starts)
    ref = tc.get((a.bias[0], 1))
    trained = {name: load_training(name, a) for name in names}  # each read once
    rows = []
    for name in a.critics:
        cfg, st, _ = trained[name]
        pr = probe_members(cfg, st, ref["obs"], buffer_obs(st, BUFFER_STATES))
        rows.append(critic_row(name, cfg, pr, ref["one_step"]))
        print(f"{name}: critics' dQ/da {rows[-1]['lqr_slope']:+.3f} on the LQR's states "
              f"(true {rows[-1]['true_mean']:+.3f}), Q range {rows[-1]['q_range']:.2f} on "
              "the buffer's")
    stopped = False
    try:
        prows = (policy_credit(env, keys, phys, starts, a.policy_credit,
                               trained[a.policy_credit], a) if a.policy_credit else [])
    except KeyboardInterrupt:  # sections 1-2 are done: write them, say 3 did not finish
        prows, stopped = [], True
        print("stopped during section 3: writing sections 1-2", file=sys.stderr)
    write_results(a, sz, env, starts, tc, rows, prows, time.monotonic() - t0, stopped)
    return 130 if stopped else 0


def write_results(a, sz, env, starts, tc, rows, prows, wall, stopped=False) -> None:
    """action_credit.json, .png and .md (its Discussion kept); ``stopped``: section 3 was
    interrupted, so its rows are absent and the files say so."""
    doc = {"true": [{"bias": b, "hold": h, **{k: {q: np.asarray(v[q]).tolist() for q in
                                                    ("mean", "se", "sd")}
                                               for k, v in c.items() if k != "obs"}}
                    for (b, h), c in tc.items()],
           "critics": rows, "policy_credit": {"candidate": a.policy_credit, "rows": prows},
           "starts": list(starts), "trials": sz.trials, "delta": DELTA,
           "gamma": GAMMA, "wall_s": wall, "quick": a.quick, "section_3_stopped": stopped,
           "measured": C.provenance()}
    C.write(a.out_dir, "action_credit.json", json.dumps(doc, indent=1) + "\n")
    plot(tc, rows, os.path.join(a.out_dir, "action_credit.png"))
    md = os.path.join(a.out_dir, "action_credit.md")
    discussion = C.keep_section(md, "Discussion", "(to be written after reading the numbers)\n")
    text = (C.header("Action credit: the slope dQ/da eq. (6) gives a residual, and the critics'",
                     sz, a.quick, wall, mode=("QUICK (CPU smoke run, not a result)" if a.quick
                                              else "evaluation of fixed controllers and of "
                                              "trained critics, no training"),
                     trains=False, plant=env.config.plant)
            + f"\nTask 2 (velocity), case 1; {sz.trials} trials x {len(starts)} start ticks "
              f"({starts[0]}-{starts[-1]}); delta = {DELTA} N m; gamma = {GAMMA} per decision. "
              "Slopes in eq. (6)'s reward per N m of tau_phi (mean ± standard error over "
              "the states).\n\n## 1. The true slope, by term\n\n" + true_table(tc)
            + "\n\n## 2. The critics' slope (b = 0, one-tick decisions)\n\n"
            + (critic_tables(rows) if rows else "(no --critics given)")
            + "\n\n## 3. The critics against their own policy's slope\n\n"
            + (policy_table(a.policy_credit, prows) if prows else
               "(stopped (SIGINT) before this section finished: no rows)" if stopped else
               "(no --policy-credit given)")
            + "\n\n![action credit](action_credit.png)\n\n## Discussion\n\n" + discussion)
    C.write(a.out_dir, "action_credit.md", text)
    print(f"wrote {md}")


if __name__ == "__main__":
    C.run_script(main)

"""A trained ensemble executed by other rules than its own: eq. (3)'s fusion against the
members alone. No training.

Issue #7's time-to-target misses (Hybrid LMC stays near the LQR's position RMSE) and
``residual_headroom.md`` shows that residuals of much higher eq. (6) return exist within
the action bound. This script asks where a trained Hybrid LMC (default: the shipped
pretrained policy, Table II's best seed) loses: in its members, or in the fusion that
executes them. The same actors, deterministic, on the tables' trials (Tasks 2 and 3,
cases 1-3), under each rule:

- fused, sigma_H^2 = 0.4: eq. (3) with the paper's LQR variance (the method's own rule);
- fused with sigma_H^2 = 4 and 40: a weaker pull of mu_phi toward mu_H;
- the ensemble mean alone, tanh(mu_Pi) (eq. (4), no prior);
- each member alone, tanh(mu_m).

Every rule executes tau_LQR + the rule's torque (the method's lqr_in_loop). All rules are
one hand-made policy with the rule as data (member weights, prior variance), so they run
in one compiled evaluation.

    python experiments/execution_rules.py [--policy NPZ] [--quick]
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common as C  # noqa: E402

from hybrid_lmc_jax.agents import (  # noqa: E402
    GaussianActor,
    member_moments,
    mixture_moments,
    product_with_prior,
)

NAME = "execution_rules"
EVAL_TASKS = ("velocity", "position")
NO_PRIOR = 1e12  # sigma_H^2 so large that mu_phi = mu_Pi to float precision
PRIORS = (4.0, 40.0)
HEADROOM = os.path.join(C.ROOT, "experiments", "results", "residual_headroom.json")


class RulesError(ValueError):
    """A policy this script cannot use (one line, exit 2)."""


def rule_policy(spec):
    """``(p, obs, tau_lqr, key) -> action``: tanh(mu_phi) of eq. (3) for the mixture of the
    members in proportions ``p["weights"]`` (M,) and the prior variance ``p["var_h"]``;
    with uniform weights and var_h = sigma_H^2 it is the method's deterministic action."""
    actor = GaussianActor(spec.act_dim, spec.sac.hidden)

    def apply(p, obs, tau_lqr, key):
        del key
        mu_m, var_m = member_moments(actor, p["actor"], (obs - p["obs_mean"]) / p["obs_std"])
        mu_pi, var_pi = mixture_moments(mu_m, var_m, p["weights"])
        mu_h = jnp.broadcast_to(tau_lqr / spec.prior_units, mu_pi.shape)  # eq. (3)'s mu_H
        return jnp.tanh(product_with_prior(mu_pi, var_pi, mu_h, p["var_h"])[0])

    return apply


def rules(members: int, sigma_h2: float) -> list[tuple[str, np.ndarray, float]]:
    """(name, weights (M,), var_h) of every rule, the method's own first."""
    ones = np.ones((members,), np.float32)
    out = [(f"fused, sigma_H^2 = {sigma_h2:g} (the method)", ones, sigma_h2)]
    out += [(f"fused, sigma_H^2 = {s:g}", ones, s) for s in PRIORS]
    out.append(("ensemble mean, no prior", ones, NO_PRIOR))
    out += [(f"member {m} alone", np.eye(members, dtype=np.float32)[m], NO_PRIOR)
            for m in range(members)]
    return out


def load(path: str):
    """(spec, params, env config) of a fused policy file; RulesError for any other."""
    from hybrid_lmc_jax.evaluation.evaluate import exported_params
    from hybrid_lmc_jax.export import load_policy

    try:
        loaded = load_policy(path)
    except ValueError as e:
        raise RulesError(str(e)) from None
    if loaded.spec.method.fusion != "fused":
        raise RulesError(f"{path}: method {loaded.spec.method.name} has no ensemble to fuse "
                         f"(use a bcf or hybrid_lmc export)")
    return loaded.spec, exported_params(loaded), loaded.env_config


def evaluate(spec, params, env_cfg, trials: int) -> tuple[list[str], dict]:
    """Every rule's and the LQR's position RMSE, return and lasted per task and case."""
    members = jax.tree_util.tree_leaves(params["actor"])[0].shape[0]
    rs = rules(members, spec.sigma_h2)
    batched = {k: np.repeat(np.asarray(v)[None], len(rs), 0)
               for k, v in (("obs_mean", params["obs_mean"]), ("obs_std", params["obs_std"]))}
    batched["actor"] = jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x)[None], len(rs), 0),
                                              params["actor"])
    batched["weights"] = np.stack([w for _, w, _ in rs])
    batched["var_h"] = np.asarray([v for _, _, v in rs], np.float32)
    lqr_on = [float(spec.method.lqr_in_loop)] * len(rs)
    cells = C.evaluate_grid(env_cfg, None, batched, lqr_on, EVAL_TASKS, trials=trials,
                            policy=rule_policy(spec))
    lqr = C.evaluate_grid(env_cfg, None, np.zeros((1,)), [1.0], EVAL_TASKS, trials=trials,
                          lqr_only=True)
    def policy_cells(c, i):
        return {t: {case: dict(position=float(c.rmse[i, a, b, :, 0].mean()),
                               ret=float(c.ret[i, a, b].mean()),
                               lasted=float(c.lasted[i, a, b].mean()))
                    for b, case in enumerate(C.CASE_NAMES)}
                for a, t in enumerate(EVAL_TASKS)}

    out = {"lqr": policy_cells(lqr, 0)}
    out.update({name: policy_cells(cells, i) for i, (name, _, _) in enumerate(rs)})
    return list(out), out


def headroom() -> dict | None:
    """residual_headroom's highest-return gain on Task 2 case 1 (the LQR alone), if present."""
    try:
        s = json.load(open(HEADROOM))["sweep"]
    except (OSError, ValueError, KeyError):
        return None
    ok = [i for i, lasted in enumerate(s["lasted"]) if lasted > 0.999]
    i = max(ok, key=lambda j: s["ret"][j])
    return dict(gain=s["gain"][i], position=s["position"][i], ret=s["ret"][i])


def table(names: list[str], res: dict) -> str:
    cols = [(t, c) for t in EVAL_TASKS for c in C.CASE_NAMES]
    head = " | ".join(f"{t} {c}" for t, c in cols)
    lines = [f"| rule | {head} | mean x LQR | return, velocity case1 | lasted |",
             "|" + "---|" * (len(cols) + 4)]
    for n in names:
        ratios = [res[n][t][c]["position"] / res["lqr"][t][c]["position"] for t, c in cols]
        lasted = min(res[n][t][c]["lasted"] for t, c in cols)
        lines.append(f"| {n} | " + " | ".join(f"{res[n][t][c]['position']:.3f} ({r:.2f})"
                                               for (t, c), r in zip(cols, ratios, strict=True))
                     + f" | {np.mean(ratios):.2f} | {res[n]['velocity']['case1']['ret']:.0f} "
                       f"| {lasted:.2f} |")
    return "\n".join(lines)


def plot(names: list[str], res: dict, room: dict | None, path: str) -> None:
    from matplotlib.figure import Figure

    from hybrid_lmc_jax.evaluation.plots import save_figure

    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.subplots()
    v = {n: res[n]["velocity"]["case1"] for n in names}
    mem = [n for n in names if n.startswith("member")]
    ax.scatter([v[n]["position"] for n in mem], [v[n]["ret"] for n in mem], s=18,
               label="one member alone")
    for n, mk in zip([n for n in names if n not in mem], "*Dsov", strict=False):
        ax.scatter([v[n]["position"]], [v[n]["ret"]], s=60, marker=mk, label=n)
    if room:
        ax.scatter([room["position"]], [room["ret"]], s=60, marker="P", c="k",
                   label=f"LQR K={room['gain']} (residual_headroom)")
    ax.axvline(0.6 * v["lqr"]["position"], ls="--", c="gray", lw=1, label="0.6 x LQR")
    ax.set_xlabel("position RMSE (m), Task 2 case 1")
    ax.set_ylabel("eq. (6) return, one episode")
    ax.legend(fontsize=7)
    save_figure(fig, path)


def main(argv=None) -> int:
    extra = (("--policy", dict(default="pretrained", metavar="NPZ",
                               help="a bcf or hybrid_lmc export (default: the shipped "
                                    "pretrained Hybrid LMC)")),)
    a = C.parse_args(__doc__.splitlines()[0], argv, extra)
    sz = C.size(a.quick, trials=a.trials)
    try:
        spec, params, trained_env = load(a.policy)
    except RulesError as e:
        print(f"{NAME}: {e}", file=sys.stderr)
        return 2
    # the policy's own env (observation mask, LQR gains, action bound) on the tables' tasks
    env_cfg = dataclasses.replace(trained_env, task=EVAL_TASKS[0], tasks=EVAL_TASKS,
                                  episode_time=sz.episode_time)
    t0 = time.monotonic()
    names, res = evaluate(spec, params, env_cfg, sz.trials)
    wall = time.monotonic() - t0
    room = None if a.quick else headroom()
    C.write(a.out_dir, NAME + ".json", json.dumps(
        dict(policy=a.policy, method=spec.method.name, rules=names, cells=res, headroom=room,
             trials=sz.trials, episode_time=sz.episode_time, wall_s=wall, quick=a.quick),
        indent=1) + "\n")
    plot(names, res, room, os.path.join(a.out_dir, NAME + ".png"))
    md = os.path.join(a.out_dir, NAME + ".md")
    discussion = C.keep_section(md, "Discussion", "(to be written after reading the numbers)\n")
    text = (C.header("Execution rules: a trained ensemble fused and alone", sz, a.quick, wall,
                     mode="QUICK (CPU smoke run, not a result)" if a.quick
                     else "full-size evaluation, no training", trains=False)
            + f"\nPolicy: {a.policy} ({spec.method.name}, "
              f"{sum(n.startswith('member') for n in names)} members). Position RMSE (m) "
              f"and its ratio to the LQR's on the same trials; the return is eq. (6) summed "
              f"over one episode; lasted: the smallest mean fraction of the episode over the "
              f"cells.\n\n" + table(names, res) + "\n\n"
            + (f"residual_headroom's highest-return LQR gain {room['gain']} on Task 2 case "
               f"1: position {room['position']:.3f} m, return {room['ret']:.0f}.\n\n"
               if room else "")
            + f"![rules]({NAME}.png)\n\n## Discussion\n\n{discussion}")
    C.write(a.out_dir, NAME + ".md", text)
    print(f"wrote {md} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The ensemble's critic layers as one batched matmul (einsum over members x critics)
against the trainer's vmap of the flax ``Critic``: same step, its compiled dots, its time.

Issue 28, goal 1 (M = 10 <= 1.3 x M = 1 per update at batch 256, float32) names this the
first thing to measure. Both forms run the SAME twin-critic step for M members (obs 15,
act 1, each member its own minibatch of random transitions): the TD loss of Q against
y = r + gamma d min_c Q'_c(s', a') of the target critics, its value_and_grad, an Adam step
and the Polyak update, U steps in one jitted ``lax.scan``. ``vmap``: ``networks.Critic``
under ``jax.vmap`` over stacked parameters, as the trainer does; ``einsum``: the same
arrays, each layer ``einsum('mcbi,mcio->mcbo', x, W) + b`` (the first ``'mbi,mcio->mcbo'``:
a member's critics share (s, a)). Their losses from identical parameters, data and keys
must agree (asserted); the optimized HLO of each is counted (matmuls and their sizes,
fusions, while loops; the scan body, one step, once); each is timed (a warm-up call, the
median of ``--reps`` synchronized calls). Writes ``OUT/ensemble_einsum.{json,md}``.

    python experiments/ensemble_einsum.py            # M = 1, 10, batch 256, U = 200 (GPU)
    python experiments/ensemble_einsum.py --quick    # U = 20: a CPU run
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common as C  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402
from update_profile import hlo_counts, write_profile  # noqa: E402

from hybrid_lmc_jax import bench  # noqa: E402
from hybrid_lmc_jax.agents.networks import Critic  # noqa: E402
from hybrid_lmc_jax.provenance import device_info, environment_record  # noqa: E402

OBS, ACT, GAMMA, POLYAK, LR = 15, 1, 0.99, 0.995, 1e-3
N_DATA, CHECK_STEPS, TOL = 65_536, 3, 1e-3  # buffer; the losses agree over 3 steps to 1e-3


def init_problem(members: int, hidden, n_data: int = N_DATA, seed: int = 0):
    """(Critic, its parameters stacked over M members, a buffer of random transitions)."""
    critic = Critic(tuple(hidden))
    k_p, *k = jax.random.split(jax.random.PRNGKey(seed), 7)
    params = jax.vmap(critic.init, in_axes=(0, None, None))(
        jax.random.split(k_p, members), jnp.zeros(OBS), jnp.zeros(ACT))
    def unit(i, *shape):
        return jax.random.uniform(k[i], (n_data, *shape), minval=-1.0, maxval=1.0)
    data = dict(obs=jax.random.normal(k[0], (n_data, OBS)), act=unit(1, ACT),
                reward=jax.random.normal(k[2], (n_data,)), next_act=unit(4, ACT),
                next_obs=jax.random.normal(k[3], (n_data, OBS)),
                discount=(unit(5) > -0.98).astype(jnp.float32))
    return critic, params, data


def to_einsum(params) -> list[dict]:
    """The Critic's stacked parameters as layers {kernel (M, C, in, out), bias (M, C, out)}."""
    (net,) = params["params"].values()
    return [dict(net[f"Dense_{i}"]) for i in range(len(net))]


def q_einsum(layers, obs, act):
    """Q of every member and critic: obs (M, B, obs), act (M, B, act) -> (M, C, B)."""
    x = jnp.concatenate([obs, act], axis=-1)
    for i, layer in enumerate(layers):
        spec = "mcbi,mcio->mcbo" if i else "mbi,mcio->mcbo"
        x = jnp.einsum(spec, jax.nn.relu(x) if i else x, layer["kernel"])
        x = x + layer["bias"][:, :, None, :]
    return x[..., 0]


def _td_loss(q, next_q, b, axis: int):
    """0.5 mean_B sum_c (Q_c - y)^2, y = r + gamma d min_c Q'_c; the critics on ``axis``."""
    y = jax.lax.stop_gradient(b["reward"] + GAMMA * b["discount"] * jnp.min(next_q, axis))
    err = q - jnp.expand_dims(y, axis)
    return 0.5 * jnp.mean(jnp.sum(err * err, axis=axis), axis=-1)


def _step(opt, loss):
    """(state, batch) -> (state, losses): ``loss``'s gradient, an Adam step, Polyak."""
    def step(state, b):
        p, tp, os_ = state
        (_, per), g = jax.value_and_grad(loss, has_aux=True)(p, tp, b)
        upd, os_ = opt.update(g, os_, p)
        p = optax.apply_updates(p, upd)
        return (p, jax.tree.map(lambda t, o: POLYAK * t + (1 - POLYAK) * o, tp, p), os_), per
    return step


def make_form(form: str, critic, params):
    """(step(state, batches) -> (state, losses (M,)), initial state): ``vmap``, one member's
    step under jax.vmap (the trainer's layout); ``einsum``, one batched matmul a layer."""
    opt = optax.adam(LR)

    def loss_one(p, tp, b):  # one member: Q (B, C)
        v = _td_loss(critic.apply(p, b["obs"], b["act"]),
                     critic.apply(tp, b["next_obs"], b["next_act"]), b, -1)
        return v, v
    def loss_all(p, tp, b):  # all members: Q (M, C, B); summed: d sum/d p_m = d loss_m/d p_m
        per = _td_loss(q_einsum(p, b["obs"], b["act"]),
                       q_einsum(tp, b["next_obs"], b["next_act"]), b, 1)
        return jnp.sum(per), per
    if form == "vmap":
        return jax.vmap(_step(opt, loss_one)), (params, params, jax.vmap(opt.init)(params))
    layers = to_einsum(params)
    return _step(opt, loss_all), (layers, layers, opt.init(layers))


def program(step, members: int, batch: int, steps: int):
    """jit(state, data, key) -> (state, losses (U, M)): U steps, each member its batch."""
    def run(state, data, key):
        def body(s, k):
            idx = jax.random.randint(k, (members, batch), 0, data["obs"].shape[0])
            return step(s, jax.tree.map(lambda x: x[idx], data))
        return jax.lax.scan(body, state, jax.random.split(key, steps))
    return jax.jit(run)


_DEF = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = (\([^)]*\)|\S+) ([\w\-]+)\((.*)$", re.M)


def _shape(s: str) -> str:
    return re.sub(r"\{[^}]*\}", "", s).strip("()").split(", ")[0]


def _size(lhs: str, rhs: str, rest: str) -> str:
    """A matmul's size without layouts: batch b, free dims m <= n, contraction k."""
    def dims(key):
        m = re.search(key + r'\w*"?\s*[:=]\s*[\[{]([^\]}]*)', rest)
        return [int(x.strip(' "')) for x in m.group(1).split(",") if x.strip(' "')] if m else []
    lo, ro = ([int(d) for d in re.findall(r"\d+", s.split("[", 1)[-1])] for s in (lhs, rhs))
    if not lo or not ro:
        return "?"
    b = math.prod(lo[i] for i in dims("lhs_batch_dim"))
    k = math.prod(lo[i] for i in dims("lhs_contracting_dim"))
    m, n = sorted((math.prod(lo) // (b * k), math.prod(ro) // (b * k)))
    return f"b {b}, m {m}, n {n}, k {k}"


def matmul_counts(text: str) -> dict:
    """Matmul-like ops of an optimized HLO module's text: ``dots`` (fused ones included),
    ``gemm_calls`` (custom calls to gemm / matmul / cuBLAS targets), ``gemm_fusions`` (their
    dot is among ``dots``), ``convolutions``, ``matmuls`` (dots + gemm calls + convolutions),
    ``shapes`` ("out = lhs x rhs", counted) and ``sizes`` (:func:`_size`, counted)."""
    defs = [m.groups() for m in _DEF.finditer(text)]
    shape_of = {name: _shape(sh) for name, sh, _, _ in defs}
    n, shapes, sizes = collections.Counter(), collections.Counter(), collections.Counter()
    for name, sh, op, rest in defs:
        target = re.search(r'custom_call_target="([^"]+)"', rest)
        gemm_call = op == "custom-call" and target and re.search(
            r"gemm|matmul|cublas", target.group(1), re.I)
        n["gemm_fusions"] += op == "fusion" and ("gemm_fusion" in name or "triton_gemm" in rest)
        if op not in ("dot", "convolution") and not gemm_call:
            continue
        n["dots" if op == "dot" else "gemm_calls" if gemm_call else "convolutions"] += 1
        args = [shape_of.get(a.split()[-1].lstrip("%"), "?")
                for a in rest.split(")")[0].split(",") if a.strip()][:2] + ["?", "?"]
        tag = "" if op == "dot" else f"{target.group(1) if target else op} "
        shapes[f"{tag}{_shape(sh)} = {args[0]} x {args[1]}"] += 1
        sizes[tag + (_size(args[0], args[1], rest) if op != "convolution" else _shape(sh))] += 1
    out = {k: n[k] for k in ("dots", "gemm_calls", "gemm_fusions", "convolutions")}
    out["matmuls"] = out["dots"] + out["gemm_calls"] + out["convolutions"]
    for key, c in (("shapes", shapes), ("sizes", sizes)):
        out[key] = dict(sorted(c.items(), key=lambda kv: (-kv[1], kv[0])))
    return out


def measure(form: str, members: int, hidden, batch: int, steps: int, reps: int) -> dict:
    """One form at M members: compile, count its HLO, time it; its losses (U, M)."""
    critic, params, data = init_problem(members, hidden)
    step, state = make_form(form, critic, params)
    run, key = program(step, members, batch, steps), jax.random.PRNGKey(1)
    compiled, compile_s = bench.compile_ahead(run, state, data, key)
    first, times, (_, losses) = bench.timed(lambda: compiled(state, data, key), reps)
    med, text = bench.median_of(times), compiled.as_text()
    return {"form": form, "members": members, "card": jax.devices()[0].device_kind,
            "compile_s": compile_s, "first_call_s": first, "call_s": times,
            "ms_per_step": 1e3 * med / steps, "spread": (max(times) - min(times)) / med,
            "hlo": hlo_counts(text), "matmul": matmul_counts(text), "losses": losses}


def compare_losses(a, b, steps: int = CHECK_STEPS, tol: float = TOL) -> dict:
    """Max |a - b| over the first ``steps`` steps (and over all), relative to max |a|."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    d = float(jnp.max(jnp.abs(a[:steps] - b[:steps])))
    rel = d / max(float(jnp.max(jnp.abs(a[:steps]))), 1e-30)
    return {"steps": int(min(steps, a.shape[0])), "max_abs_diff": d, "max_rel_diff": rel,
            "max_abs_diff_all_steps": float(jnp.max(jnp.abs(a - b))), "tol": tol,
            "ok": bool(rel <= tol)}


def meaning(rows: list[dict], checks: dict, base: int) -> str:
    """The 'what it means' paragraph, from the numbers alone."""
    by = {(r["form"], r["members"]): r for r in rows}
    out = ["Both forms computed the same losses (largest relative difference "
           f"{max(c['max_rel_diff'] for c in checks.values()):.1e})."]
    for m in sorted({r["members"] for r in rows}):
        v, e = by["vmap", m], by["einsum", m]
        vm, em = v["matmul"], e["matmul"]
        moved = collections.Counter(em["shapes"]) - collections.Counter(vm["shapes"])
        dots = f"{em['matmuls']} matmuls against vmap's {vm['matmuls']}, " + (
            "with the same shapes" if vm["shapes"] == em["shapes"] else "of the same sizes, "
            f"{sum(moved.values())} of them with an operand or output transposed"
            if vm["sizes"] == em["sizes"] else "of other sizes")
        rel, noise = e["ms_per_step"] / v["ms_per_step"] - 1, max(v["spread"], e["spread"])
        out.append(f"At M = {m} the einsum form compiles to {dots} ({e['hlo']['fusions']} "
                   f"fusions against {v['hlo']['fusions']}); it took {e['ms_per_step']:.3f} "
                   f"against {v['ms_per_step']:.3f} ms/step ({100 * rel:+.1f} %, "
                   f"{'within' if abs(rel) <= noise else 'beyond'} the timed calls' spread "
                   f"of {100 * noise:.1f} %).")
        if m != base:
            rv, r_e = v["ratio"], e["ratio"]
            spread = max(rv * (v["spread"] + by["vmap", base]["spread"]),
                         r_e * (e["spread"] + by["einsum", base]["spread"]))
            out.append(f"M = {m} / M = {base}: vmap {rv:.2f} x, einsum {r_e:.2f} x, a "
                       f"difference of {abs(r_e - rv):.2f}, " + ("less" if abs(r_e - rv) <
                       spread else "more") + " than the calls' spread alone can move a ratio"
                       f" (~{spread:.2f})" + (": this run does not tell the two forms apart."
                                              if abs(r_e - rv) < spread else "."))
        if (base, m) == (1, 10):
            out.append("Issue 28's M = 10 <= 1.3 x M = 1 is " + " by vmap and ".join(
                "met" if x <= 1.3 else "missed" for x in (rv, r_e))
                + f" by einsum on this device ({v['card']}).")
    return " ".join(out)


def report(doc: dict) -> str:
    env, pr, prm = doc["environment"], doc["provenance"], doc["params"]
    lines = ["# Ensemble critic step: one einsum over members x critics vs vmap of Critic\n",
             f"- device: {pr['card']} ({pr['platform']}); jax {env['versions'].get('jax')}",
             f"- commit: {pr['commit']}", f"- date: {pr['date']}", f"- command: `{doc['command']}`",
             f"- {doc['mode']}: hidden {prm['hidden']}, batch {prm['batch']} per member, obs "
             f"{OBS}, act {ACT}, float32, U = {prm['steps']} steps a call, buffer {N_DATA:,}; "
             "a step = minibatches, target Q, TD loss, value_and_grad, Adam, Polyak; ms/step "
             f"= median of {prm['reps']} calls / U; spread = (max - min) / median of them\n",
             f"| form | M | ms/step | x M={prm['members'][0]} | spread | matmuls (dots / "
             "gemm calls / gemm fusions) | fusions | whiles | compile (s) | losses' max "
             f"abs (rel) diff from vmap's, first {CHECK_STEPS} steps |", "|---" * 10 + "|"]
    for r in doc["rows"]:
        mm, c = r["matmul"], doc["checks"][str(r["members"])]
        lines.append(f"| {r['form']} | {r['members']} | {r['ms_per_step']:.3f} | "
                     f"{r['ratio']:.2f} | {100 * r['spread']:.1f} % | {mm['matmuls']} "
                     f"({mm['dots']} / {mm['gemm_calls']} / {mm['gemm_fusions']}) | "
                     f"{r['hlo']['fusions']} | {r['hlo']['whiles']} | {r['compile_s']:.1f} | "
                     + ("- |" if r["form"] == "vmap" else
                        f"{c['max_abs_diff']:.1e} ({c['max_rel_diff']:.1e}) |"))
    lines.append("\n## Matmuls of one step: count x size (batch b, free dims m <= n, "
                 "contraction k; exact shapes in the JSON)\n")
    for r in doc["rows"]:
        lines += [f"{r['form']}, M = {r['members']}:\n", "```"]
        lines += [f"{n:3d} x {s}" for s, n in r["matmul"]["sizes"].items()] + ["```\n"]
    return "\n".join(lines + ["## What it means\n", doc["meaning"]]) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="U = 20 steps per call (a CPU run)")
    ints = {"type": lambda t: [C._positive(x) for x in t.split(",")]}
    p.add_argument("--members", default=[1, 10], help="member counts (ratios to the first)", **ints)
    p.add_argument("--hidden", default=[256, 256], help="hidden widths", **ints)
    for flag, default, what in (("--batch", 256, "minibatch per member"),
                                ("--steps", None, "U, steps per call (default 200, quick 20)"),
                                ("--reps", 3, "timed calls (their median)")):
        p.add_argument(flag, type=C._positive, default=default, help=what)
    p.add_argument("--out-dir", default=os.path.join(C.ROOT, "experiments", "results"))
    p.add_argument("--work-dir", help="unused (gpu_session.sh's exp stage passes one)")
    a = p.parse_args(argv)
    steps = a.steps or (20 if a.quick else 200)
    rows, checks = [], {}
    for m in a.members:
        pair = [measure(f, m, a.hidden, a.batch, steps, a.reps) for f in ("vmap", "einsum")]
        checks[m] = c = compare_losses(*(r["losses"] for r in pair))
        print("; ".join(f"{r['form']} M={m}: {r['ms_per_step']:.3f} ms/step, "
                        f"{r['matmul']['matmuls']} matmuls" for r in pair)
              + f"; losses' max |diff| {c['max_abs_diff']:.2e}")
        if not c["ok"]:
            raise AssertionError(f"M={m}: the einsum form's losses differ from vmap's: {c}")
        rows += pair
    base = {r["form"]: r["ms_per_step"] for r in rows if r["members"] == a.members[0]}
    for r in rows:
        r["ratio"] = r["ms_per_step"] / base[r["form"]]
        r["losses_first"] = r.pop("losses")[:CHECK_STEPS].tolist()
    full = (a.members, a.hidden, a.batch, steps) == ([1, 10], [256, 256], 256, 200)
    doc = {"environment": environment_record(device_info(), None), "provenance": C.provenance(),
           "command": " ".join(["python experiments/ensemble_einsum.py"]
                               + list(sys.argv[1:] if argv is None else argv)),
           "mode": "QUICK (a CPU-sized run)" if a.quick else "full size" if full else "OTHER size",
           "params": {"quick": a.quick, "members": a.members, "hidden": a.hidden,
                      "batch": a.batch, "steps": steps, "reps": a.reps, "data": N_DATA},
           "checks": {str(m): c for m, c in checks.items()}, "rows": rows,
           "meaning": meaning(rows, checks, a.members[0])}
    write_profile(a.out_dir, "ensemble_einsum", doc, report(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())

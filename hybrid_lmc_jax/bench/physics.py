"""Section 1, ``physics``: physics steps/s and env steps/s of the SATYRR env with the LQR
in the loop (zero policy action, ``lqr_in_loop=True``), a jitted ``lax.scan`` of T control
ticks over ``vmap(env.step)`` of N envs created with ``reset_with`` over case 1; and, in
the same run, of the bare two-wheel reference model (:mod:`hybrid_lmc_jax.bench.reference`:
the same 2 ms step and solver options, an LQR on its pitch every physics step, as
docs/design.md's throughput reference), scanned over the same number of physics steps.
env / reference is what the env's own work (torso slide, height/yaw PD, references,
observation, reward, per-env model parameters) costs."""

from __future__ import annotations

import gc

import jax
import jax.numpy as jnp

from hybrid_lmc_jax.bench.plan import Plan, sim_options
from hybrid_lmc_jax.bench.reference import TwoWheelReference
from hybrid_lmc_jax.bench.timing import (
    Budget,
    block_ready,
    compile_ahead,
    err,
    log,
    median_of,
    timed,
)
from hybrid_lmc_jax.envs import EnvConfig, SatyrrEnv
from hybrid_lmc_jax.evaluation.rollout import lqr_policy
from hybrid_lmc_jax.robot import get_case


def _env_program(env, ticks: int):
    """states -> (states, fell fraction, all finite): T ticks of vmap(env.step), LQR only."""
    act = jax.vmap(lqr_policy, in_axes=(None, 0, 0, None))
    key = jax.random.PRNGKey(0)

    def run(states):
        def body(st, _):
            return jax.vmap(env.step)(st, act(None, st.obs, st.info["tau_lqr"], key)), None

        st, _ = jax.lax.scan(body, states, None, length=ticks)
        return st, jnp.mean(st.done), jnp.all(jnp.isfinite(st.pipeline_state.qpos))

    return jax.jit(run)


def _reference_program(ref: TwoWheelReference, steps: int):
    def run(data):
        def body(d, _):
            return jax.vmap(ref.step)(d), None

        d, _ = jax.lax.scan(body, data, None, length=steps)
        upright = jnp.mean((jnp.abs(ref.pitch(d)) < 0.6).astype(jnp.float32))
        return d, upright, jnp.all(jnp.isfinite(d.qpos))

    return jax.jit(run)


def _measure_rollout(kind, n, steps_per_call, phys_per_call, program, state, reps) -> dict:
    compiled, c_s = compile_ahead(program, state)
    first, times, out = timed(lambda: compiled(state), reps)
    med = median_of(times)
    row = {"model": kind, "envs": n, "physics_steps_per_call": phys_per_call,
           "ticks_per_call": steps_per_call, "compile_s": c_s, "first_call_s": first,
           "times_s": times, "median_s": med,
           "physics_steps_per_s": n * phys_per_call / med,
           "env_steps_per_s": n * steps_per_call / med, "finite": bool(out[2]),
           "status": "ok"}
    if kind == "env":
        row["fell_fraction"] = float(out[1])
    else:
        row["upright_fraction"] = float(out[1])
    return row


def section_physics(plan: Plan, budget: Budget) -> dict:
    case1 = get_case("case1")
    env = SatyrrEnv(EnvConfig(task="velocity", params=case1, lqr_in_loop=True,
                              sim=sim_options(plan)))
    ref = TwoWheelReference(env.config.sim)
    sub = env.n_substeps
    ticks = plan.env_ticks
    phys = ticks * sub
    env_prog = _env_program(env, ticks)
    ref_prog = _reference_program(ref, phys)
    reset = jax.jit(jax.vmap(env.reset_with))
    ref_init = jax.jit(jax.vmap(ref.init))
    rows: list[dict] = []
    cost: dict[str, tuple[float, float]] = {}  # kind -> (s per env-physics-step, compile s)
    for n in plan.env_counts:
        for kind in ("env", "reference"):
            if kind in cost:
                per, comp = cost[kind]
                est = comp + (plan.reps + 1) * per * n * phys
                if est > budget.left:
                    rows.append({"model": kind, "envs": n, "status": "skipped",
                                 "error": f"estimated {est:.0f} s > {budget.left:.0f} s left "
                                          "of the section budget"})
                    log(f"1 physics: {kind} {n:,} envs skipped (budget)")
                    continue
            try:
                key = jax.random.PRNGKey(n)
                if kind == "env":
                    state = block_ready(reset(jax.random.split(key, n),
                                         env.phys_batch([case1] * n)))
                    row = _measure_rollout(kind, n, ticks, phys, env_prog, state, plan.reps)
                else:
                    lean = 0.05 * jax.random.uniform(key, (n,), minval=-1.0, maxval=1.0)
                    state = block_ready(ref_init(lean))
                    row = _measure_rollout(kind, n, phys // sub, phys, ref_prog, state,
                                           plan.reps)
                cost[kind] = (row["median_s"] / (n * phys), row["compile_s"])
                log(f"1 physics: {kind} {n:,} envs x {phys} physics steps: compile "
                    f"{row['compile_s']:.1f} s, median {row['median_s']:.3f} s -> "
                    f"{row['physics_steps_per_s']:.3g} physics steps/s")
            except Exception as e:  # noqa: BLE001 - recorded, the next row still runs
                row = {"model": kind, "envs": n, "status": "error", "error": err(e)}
                log(f"1 physics: {kind} {n:,} envs failed: {err(e)}")
            state = None
            gc.collect()
            rows.append(row)
    ratio = {}
    for n in plan.env_counts:
        e = next((r for r in rows if r["model"] == "env" and r["envs"] == n
                  and r["status"] == "ok"), None)
        f = next((r for r in rows if r["model"] == "reference" and r["envs"] == n
                  and r["status"] == "ok"), None)
        if e and f:
            ratio[str(n)] = e["physics_steps_per_s"] / f["physics_steps_per_s"]
    params = {"task": "velocity", "case": "case1", "lqr_in_loop": True, "action": "zero "
              "(lqr_policy)", "ticks_per_call": ticks, "n_substeps": sub,
              "physics_steps_per_call": phys, "timestep_s": env.config.sim.timestep,
              "reference_total_mass_kg": ref.total_mass, "reps": plan.reps,
              "env_counts": list(plan.env_counts)}
    return {"params": params, "rows": rows, "summary": {"env_over_reference": ratio}}

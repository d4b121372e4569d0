"""``hlmc eval``, ``hlmc sweep``, ``hlmc export`` and ``hlmc info``: the options turned into
validated objects (every mistake a :class:`UserError`, one line, exit 2, checked before
anything slow runs), the work in :mod:`hybrid_lmc_jax.evaluation`, and the outputs
written atomically (a failed command leaves every existing file as it was)."""

from __future__ import annotations

import json
import os
import sys

from hybrid_lmc_jax.choices import check_method, check_plant, check_task, physical_cases
from hybrid_lmc_jax.cliutil import UserError
from hybrid_lmc_jax.provenance import INFO_PACKAGES, versions

# ----------------------------------------------------------------------------- helpers


def check_output(path: str | None, flag: str) -> None:
    """UserError unless ``path`` can be written (its folder exists and is writable)."""
    if path is None:
        return
    p = os.fspath(path)
    if p == "" or os.path.isdir(p):
        raise UserError(f"{flag} {p!r}: is a directory, not a file name")
    parent = os.path.dirname(os.path.abspath(p))
    if not os.path.isdir(parent):
        raise UserError(f"{flag} {p}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UserError(f"{flag} {p}: folder {parent} is not writable")


def check_plot(path: str | None, flag: str = "--plot") -> None:
    from hybrid_lmc_jax.evaluation.plots import plot_format

    if path is None:
        return
    check_output(path, flag)
    try:
        plot_format(path)
    except ValueError as e:
        raise UserError(f"{flag} {e}") from None


def _write(fn, *args, what: str):
    """Run a writer; an OSError (disk full, permissions) becomes a one-line UserError."""
    try:
        return fn(*args)
    except OSError as e:
        raise UserError(f"cannot write {what}: {e.strerror or e}") from None


def _info(msg: str, to_json: bool) -> None:
    """Progress lines: on stderr when stdout carries JSON."""
    print(msg, file=sys.stderr if to_json else sys.stdout)


def _load(path: str):
    from hybrid_lmc_jax.export import load_policy

    try:
        return load_policy(path)
    except ValueError as e:
        raise UserError(str(e)) from None


def _check_counts(trials: int, episode_time: float | None) -> None:
    if trials < 1:
        raise UserError(f"--trials must be >= 1, got {trials}")
    if episode_time is not None and not episode_time > 0:
        raise UserError(f"--episode-time must be > 0 s, got {episode_time:g}")


def _policy_source(policy, method) -> None:
    if (policy is None) == (method is None):
        raise UserError("give either --policy NPZ (an exported policy) or --method lqr")
    if method is not None:
        check_method(method)
        if method != "lqr":
            raise UserError(f"--method {method} needs a trained policy: pass --policy NPZ "
                            f"(only lqr evaluates without one)")


def _task_of(task: str | None, loaded: list, episode_time: float) -> str:
    """The command's task, else the policies' common training task, else velocity."""
    if task is None:
        stored = sorted({lp.env_config.task for lp in loaded})
        if len(stored) > 1:
            raise UserError(f"the policies were trained on different tasks "
                            f"({', '.join(stored)}); choose one with --task")
        task = stored[0] if stored else "velocity"
    check_task(task, episode_time)
    return task


class _Setup:
    """One evaluated policy: label, method name, env config, apply, params, policy-file
    entries for the MuJoCo engine (None: lqr), and the case stored in the file."""

    def __init__(self, label, method, cfg, apply, params, raw, stored):
        self.label, self.method, self.cfg = label, method, cfg
        self.apply, self.params, self.raw, self.stored = apply, params, raw, stored


def _setups(policies, method, task, episode_time, ensemble_only, plant=None) -> list[_Setup]:
    """``plant``: run on this plant (default: each policy's own; satyrr for lqr)."""
    import dataclasses

    from hybrid_lmc_jax.envs import EnvConfig
    from hybrid_lmc_jax.evaluation.evaluate import exported_setup, lqr_setup
    from hybrid_lmc_jax.methods import FUSED_METHODS
    from hybrid_lmc_jax.robot import SimOptions, nominal

    loaded = [_load(p) for p in policies or ()]
    if method == "lqr" and ensemble_only:
        raise UserError(f"--ensemble-only applies to the ensemble methods "
                        f"({', '.join(FUSED_METHODS)})")
    ep = {} if episode_time is None else {"episode_time": float(episode_time)}
    base_ep = episode_time if episode_time is not None else (
        loaded[0].env_config.episode_time if loaded else 10.0)
    task = _task_of(task, loaded, base_ep)
    if method == "lqr":
        plant = plant or "satyrr"
        cfg, apply, params = lqr_setup(EnvConfig(task=task, sim=SimOptions(plant=plant), **ep))
        return [_Setup("lqr", "lqr", cfg, apply, params, None, nominal(plant))]
    out = []
    for path, lp in zip(policies, loaded, strict=True):
        own = lp.env_config
        sim = own.sim if plant in (None, own.plant) else dataclasses.replace(own.sim,
                                                                            plant=plant)
        try:
            cfg, apply, params, spec = exported_setup(lp, ensemble_only, task=task, tasks=(),
                                                      sim=sim, **ep)
        except ValueError as e:
            raise UserError(f"{lp.path}: {e}") from None
        stored = own.physical if own.randomize is None else nominal(own.plant)
        if sim.plant != own.plant:  # the policy's case on the other plant's robot
            stored = dataclasses.replace(stored, torso_com_x=nominal(sim.plant).torso_com_x)
        out.append(_Setup(path, spec.method.name, cfg, apply, params, lp.raw, stored))
    return out


def policy_setup(path: str) -> _Setup:
    """What ``hlmc eval --policy PATH`` evaluates with no other option: the policy on its
    own plant, task, episode and case (``.cfg``, ``.apply``, ``.params``, ``.stored``)."""
    return _setups((path,), None, None, None, False)[0]


# ----------------------------------------------------------------------------- eval


def _check_devices(devices) -> None:
    from hybrid_lmc_jax.training.sharding import resolve_devices

    try:
        resolve_devices(devices)
    except ValueError as e:
        raise UserError(str(e)) from None


def eval_command(a) -> int:
    """``hlmc eval``: see :class:`hybrid_lmc_jax.cli.EvalArgs`."""
    from hybrid_lmc_jax.evaluation.evaluate import case_record, evaluate_policy

    _policy_source(a.policy, a.method)
    _check_devices(a.devices)
    _check_counts(a.trials, a.episode_time)
    if a.engine not in ("mjx", "mujoco"):
        raise UserError(f"--engine must be mjx or mujoco, got {a.engine!r}")
    if a.plant is not None:
        check_plant(a.plant)
    check_plot(a.plot)
    check_output(a.video, "--video")
    from hybrid_lmc_jax.evaluation.render import RenderError, video_options

    try:  # the clip's options and an OpenGL backend, before any rollout
        video = video_options(a.video, a.compare, a.method, a.video_size, a.video_fps)
    except RenderError as e:
        raise UserError(str(e)) from None
    policies = None if a.policy is None else (a.policy,)
    if policies:
        from hybrid_lmc_jax.export import resolve_policy_path

        try:
            policies = (resolve_policy_path(a.policy),)
        except ValueError as e:
            raise UserError(str(e)) from None
    setup = _setups(policies, a.method, a.task, a.episode_time, a.ensemble_only, a.plant)[0]
    chosen = physical_cases((a.case,) if a.case else None, a.mass, a.gear, a.friction, a.com,
                            allow_many=False, torso_com_x=a.torso_com_x,
                            plant=setup.cfg.plant)
    params = chosen[0][1] if chosen else setup.stored
    gains = None if a.lqr_gains is None else tuple(a.lqr_gains)
    record = a.plot is not None
    if a.engine == "mujoco":
        from hybrid_lmc_jax.evaluation.mujoco_engine import controller_raw, evaluate_mujoco, lqr_raw

        raw = lqr_raw(setup.cfg) if setup.raw is None else setup.raw
        if a.ensemble_only:
            raw = controller_raw(raw, ensemble_only=True)
        res = evaluate_mujoco(setup.cfg, raw, [params], a.trials, a.seed, gains, record)
    else:
        res = evaluate_policy(setup.cfg, setup.apply, setup.params, [params], a.trials, a.seed,
                              gains, record, devices=a.devices)
    summary = res.summary(0)
    rec = case_record(params, summary)
    doc = {"method": setup.method, "task": res.task, "plant": setup.cfg.plant,
           "params": rec["params"],
           "trials": res.trials, "rmse": rec["rmse"], "fell": rec["fell"],
           "lasted": rec["lasted"]}
    if a.plot:
        from hybrid_lmc_jax.evaluation.plots import figure_bytes, tracking_figure
        from hybrid_lmc_jax.fileio import atomic_write_bytes

        fig = tracking_figure(res, 0, 0, f"{setup.method} on {res.task} ({a.engine})")
        _write(atomic_write_bytes, a.plot, figure_bytes(fig, a.plot), what=a.plot)
    if a.json:
        print(json.dumps(doc))
    else:
        print(_eval_table(doc, a.engine, a.seed, res.episode_steps * res.control_dt,
                          None if setup.raw is None else setup.label))
    if a.plot:
        _info(f"wrote {a.plot}", a.json)
    if a.video:
        from hybrid_lmc_jax.evaluation.render import eval_clip

        clip = _write(eval_clip, a.video, setup.method, setup.cfg, setup.raw, params, a.seed,
                      gains, a.compare, a.ensemble_only, *video, what=a.video)
        _info(clip.line(), a.json)
    return 0


_UNITS = {"position": "m", "velocity": "m/s", "pitch": "rad", "yaw": "rad"}


def _eval_table(doc: dict, engine: str, seed: int, episode: float, policy: str | None) -> str:
    p = doc["params"]
    source = f" ({policy})" if policy else ""
    lines = [f"{doc['method']}{source} on task {doc['task']} ({engine}, {doc['trials']} "
             f"trials of {episode:g} s, seed {seed}), plant {doc['plant']}",
             f"case: torso mass {p['mass']:g} kg, gear {p['gear']:g}, friction "
             f"{p['friction']:g}, CoM {p['com']:+g} m, torso CoM offset "
             f"{p['torso_com_x']:+g} m"]
    for i, (k, v) in enumerate(doc["rmse"].items()):
        lines.append(f"  {'RMSE' if i == 0 else '    '} {k:<9} {v:.4f} {_UNITS[k]}")
    lines.append(f"  fell          {doc['fell']} of {doc['trials']} trials")
    lines.append(f"  lasted        {100.0 * doc['lasted']:.1f} % of the episode (mean)")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- sweep


def sweep_command(a) -> int:
    """``hlmc sweep``: see :class:`hybrid_lmc_jax.cli.SweepArgs`."""
    from hybrid_lmc_jax.evaluation import sweep as S
    from hybrid_lmc_jax.robot import nominal

    _policy_source(a.policy, a.method)
    _check_counts(a.trials, a.episode_time)
    _check_devices(a.devices)
    if a.plant is not None:
        check_plant(a.plant)
    given = (a.mass, a.gear, a.friction, a.com, a.torso_com_x)
    check_output(a.out, "--out")
    check_plot(a.plot)
    policies = a.policy
    if policies:
        from hybrid_lmc_jax.export import resolve_policy_path

        try:
            policies = tuple(resolve_policy_path(p) for p in policies)
        except ValueError as e:
            raise UserError(str(e)) from None
    setups = _setups(policies, a.method, a.task, a.episode_time, a.ensemble_only, a.plant)
    plants = sorted({s.cfg.plant for s in setups})
    if len(plants) > 1:
        raise UserError(f"the policies run on different plants ({', '.join(plants)}); "
                        f"choose one with --plant")
    base = nominal(plants[0]).as_tuple()
    lists = {name: (tuple(v) if v is not None else (d,))
             for name, v, d in zip(S.AXES, given, base, strict=True)}
    try:
        points = S.grid(*lists.values())
        axes = S.choose_axes(lists, a.axes)
    except ValueError as e:
        raise UserError(str(e)) from None
    gains = None if a.lqr_gains is None else tuple(a.lqr_gains)
    all_rows, commands_yaw, task = [], False, setups[0].cfg.task
    for s in setups:
        res = S.run_sweep(s.cfg, s.apply, s.params, points, a.trials, a.seed, gains,
                          devices=a.devices)
        commands_yaw = res.commands_yaw
        all_rows.extend(S.rows(s.label, s.method, res))
    # everything rendered first, then written: a failure leaves no output half done
    from hybrid_lmc_jax.evaluation.plots import figure_bytes
    from hybrid_lmc_jax.fileio import atomic_write_bytes

    outputs = []
    if a.out:
        outputs.append((a.out, S.csv_text(all_rows, commands_yaw).encode()))
    if a.plot:
        outputs.append((a.plot, figure_bytes(S.sweep_figure(all_rows, axes), a.plot)))
    written = [_write(atomic_write_bytes, path, data, what=path) for path, data in outputs]
    if a.json:
        print(json.dumps({"task": task, "trials": a.trials, "points": len(points),
                          "axes": list(axes), "rows": all_rows}))
    elif not a.out:
        print(S.csv_text(all_rows, commands_yaw), end="")
    else:
        for s in setups:
            pr = [r for r in all_rows if r["policy"] == s.label]
            mean = sum(r["rmse_position"] for r in pr) / len(pr)
            falls = sum(r["fell"] for r in pr)
            print(f"{s.label} ({s.method}) on {task}: {len(pr)} points x {a.trials} trials, "
                  f"mean position RMSE {mean:.4f} m, {falls} trials fell")
    for p in written:
        _info(f"wrote {p}", a.json)
    return 0


# ----------------------------------------------------------------------------- export


def _read_training_dir(d: str):
    from hybrid_lmc_jax.training.configio import load_config

    if not os.path.isdir(d):
        raise UserError(f"{d}: no such training directory")
    path = os.path.join(d, "config.json")
    if not os.path.isfile(path):
        raise UserError(f"{d}: no config.json there (not a training directory of hlmc train)")
    try:
        cfg, runs = load_config(d)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise UserError(f"{path}: unreadable training config ({' '.join(str(e).split())})"
                        ) from None
    if not runs:
        raise UserError(f"{path}: lists no runs")
    return cfg, runs


def export_command(a) -> int:
    """``hlmc export``: see :class:`hybrid_lmc_jax.cli.ExportArgs`."""
    import jax

    from hybrid_lmc_jax.export import export_policy
    from hybrid_lmc_jax.run_train import run_spec_and_env
    from hybrid_lmc_jax.training.checkpoint import CheckpointManager, load_checkpoint
    from hybrid_lmc_jax.training.configio import to_dict
    from hybrid_lmc_jax.training.loop import build_program, run_state
    from hybrid_lmc_jax.training.selection import selected_actor, selection_info

    if a.out is None:
        raise UserError("give --out NPZ, the policy file to write")
    cfg, runs = _read_training_dir(a.checkpoint_dir)
    names = [r.name for r in runs]
    if a.run is None:
        if len(runs) > 1:
            raise UserError(f"{a.checkpoint_dir} holds {len(runs)} runs ({', '.join(names)}); "
                            f"choose one with --run")
        r = 0
    elif a.run in names:
        r = names.index(a.run)
    else:
        raise UserError(f"--run {a.run}: no such run in {a.checkpoint_dir} "
                        f"(runs: {', '.join(names)})")
    check_output(a.out, "--out")
    ckpt_dir = os.path.join(a.checkpoint_dir, "checkpoints")
    latest = CheckpointManager(ckpt_dir).latest()
    if latest is None:
        raise UserError(f"{a.checkpoint_dir}: no checkpoint (ckpt_*.npz) in {ckpt_dir}")
    try:
        prog = build_program(cfg, runs)
    except ValueError as e:
        raise UserError(f"{a.checkpoint_dir}: {e}") from None
    like = jax.eval_shape(prog.init)  # shapes only: nothing the size of a buffer allocated
    try:  # the agents are all an export needs: skip the buffer and the env states
        ts, meta = load_checkpoint(latest, like, exclude=("buffer", "env_state"))
    except ValueError as e:
        raise UserError(str(e)) from None
    run = runs[r]
    one = run_state(ts.replace(buffer=None, env_state=None), r)  # those were not loaded
    spec, env_cfg, actor = run_spec_and_env(prog.trainer, run, selected_actor(one, a.select))
    train_config = {**to_dict(prog.trainer.config), "run": run._asdict(),
                    "checkpoint": os.path.basename(latest), "step": meta.get("step"),
                    **selection_info(one, a.select)}
    try:
        path = export_policy(a.out, spec, actor, env_cfg, train_config)
    except OSError as e:
        raise UserError(f"cannot write {a.out}: {e.strerror or e}") from None
    except ValueError as e:
        raise UserError(f"{latest}: {e}") from None
    print(f"wrote {path} (run {run.name}, method {spec.method.name}, task {env_cfg.task}, "
          f"checkpoint step {meta.get('step')})")
    return 0


# ----------------------------------------------------------------------------- info

def policy_info(path: str) -> dict:
    """What a policy file holds (numpy only: read and validated by deploy)."""
    from hybrid_lmc_jax import deploy

    try:
        raw = deploy.read_policy(path)
    except deploy.PolicyFileError as e:
        raise UserError(str(e)) from None
    s = lambda k: deploy._str(raw, k)  # noqa: E731
    tc = json.loads(s("train_config")) if "train_config" in raw else {}
    env = json.loads(s("env_config"))
    summary = {k: tc[k] for k in ("method", "total_steps", "num_envs", "members", "batch_size",
                                  "grad_steps", "seed") if k in tc}
    run = tc.get("run")
    if isinstance(tc.get("env"), dict):
        summary["task"] = tc["env"].get("task")
    if isinstance(run, dict):  # a run of a batched program: its own task and seed
        summary.update({k: run[k] for k in ("task", "seed") if run.get(k) is not None})
    if run is not None:
        summary["run"] = run.get("name") if isinstance(run, dict) else run
    if "step" in tc:
        summary["checkpoint_step"] = tc["step"]
    summary.update({k: tc[k] for k in ("selected", "selected_env_steps") if k in tc})
    return {
        "path": path, "format": s("format"), "exported_by": s("version"),
        "method": s("method"), "fusion": s("fusion"), "learner": s("learner"),
        "lqr_in_loop": bool(raw["lqr_in_loop"]), "members": int(raw["members"]),
        "hidden": [int(h) for h in raw["hidden"]], "ensemble_only": bool(raw["ensemble_only"]),
        "obs_mask": s("obs_mask_name"), "obs_index": raw["obs_index"].tolist(),
        "action_scale": float(raw["action_scale"]), "sigma_h2": float(raw["sigma_h2"]),
        "prior_scale": deploy.prior_scale_of(raw),
        "lqr_gains": [float(k) for k in raw["lqr_K"]],
        "pd_gains": [float(k) for k in raw["pd_gains"]],
        "control_dt": float(raw["control_dt"]), "physics_dt": float(raw["physics_dt"]),
        "env": {k: env.get(k) for k in ("task", "episode_time", "params", "randomize")},
        "plant": (env.get("sim") or {}).get("plant", "wip"),
        "golden_vectors": int(raw["golden_obs"].shape[0]),
        "training": summary,
    }


def info_command(a) -> int:
    """``hlmc info``: see :class:`hybrid_lmc_jax.cli.InfoArgs`."""
    pol = None
    if a.policy is not None:
        from hybrid_lmc_jax.export import resolve_policy_path

        try:
            pol = policy_info(resolve_policy_path(a.policy))
        except ValueError as e:
            raise UserError(str(e)) from None
    import jax

    doc = {"versions": versions(INFO_PACKAGES, python=True),
           "devices": [str(d) for d in jax.devices()],
           "default_backend": jax.default_backend()}
    if pol is not None:
        doc["policy"] = pol
    if a.json:
        print(json.dumps(doc))
        return 0
    print("versions: " + ", ".join(f"{k} {v}" for k, v in doc["versions"].items()))
    print(f"devices ({doc['default_backend']}): {', '.join(doc['devices'])}")
    if pol is not None:
        print(f"policy {pol['path']} ({pol['format']}, exported by hybrid_lmc_jax "
              f"{pol['exported_by']}):")
        for k in ("method", "plant", "fusion", "lqr_in_loop", "members", "hidden",
                  "ensemble_only", "obs_mask", "obs_index", "action_scale", "sigma_h2",
                  "prior_scale", "lqr_gains",
                  "pd_gains", "control_dt", "physics_dt", "env", "golden_vectors",
                  "training"):
            print(f"  {k:<14} {pol[k]}")
    return 0



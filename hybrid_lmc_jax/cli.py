"""The ``hlmc`` command. Each subcommand is a dataclass of options (help on every field)
and a function; see :mod:`hybrid_lmc_jax.cliutil` for the parsing rules."""

from __future__ import annotations

import dataclasses
import json
import sys

from hybrid_lmc_jax.cliutil import UserError, opt, parse_floats, run_cli
from hybrid_lmc_jax.methods import FUSED_METHODS, METHOD_NAMES, METHODS, in_words

# the help texts list the methods of the table (methods.py)
_FUSED = " / ".join(FUSED_METHODS)  # "bcf / hybrid_lmc"
_FUSED_M = "/".join(sorted({str(METHODS[n].members) for n in FUSED_METHODS}))  # "10"


@dataclasses.dataclass
class LqrArgs:
    """Print an LQR gain for the linearized WIP model (eq. (1)), the closed-loop
    eigenvalues and whether the loop is stable. Without options: the paper's gain."""

    gains: tuple[float, ...] | None = opt(
        None, "a gain to check, K1,K2,K3,K4 (u = -K (q - q_des), q = [x, theta, xdot, thetadot])",
        parse=parse_floats(4, "--gains"), metavar="K1,K2,K3,K4")
    q: tuple[float, ...] | None = opt(
        None, "compute the gain with python-control's lqr for Q = diag(Q1..Q4)",
        parse=parse_floats(4, "--q"), metavar="Q1,Q2,Q3,Q4")
    r: float | None = opt(None, "input weight R for --q (default 1)")
    json: bool = opt(False, "print one JSON object instead of text")


def cmd_lqr(a: LqrArgs) -> int:
    from hybrid_lmc_jax.control import lqr

    if a.gains is not None and (a.q is not None or a.r is not None):
        raise UserError("give either --gains or --q/--r, not both")
    try:
        if a.gains is not None:
            rep = lqr.report(a.gains, "given")
        elif a.q is not None or a.r is not None:
            q = a.q if a.q is not None else lqr.DEFAULT_Q
            r = a.r if a.r is not None else lqr.DEFAULT_R
            rep = lqr.report(lqr.lqr_gain(q, r), f"control.lqr(Q=diag{tuple(q)}, R={r:g})")
        else:
            rep = lqr.report(lqr.PAPER_K, "paper (Section II-A)")
    except ValueError as e:
        raise UserError(str(e)) from None
    if a.json:
        print(json.dumps(rep.as_json()))
        return 0
    print(f"gain K = [{', '.join(f'{k:.4g}' for k in rep.gain)}]   ({rep.source})")
    print("closed-loop eigenvalues of A - B K:")
    for e in rep.eigenvalues:
        print(f"  {e.real:+.4f} {e.imag:+.4f}j")
    print(f"max real part {rep.max_real:+.4f}: {'STABLE' if rep.stable else 'UNSTABLE'}")
    return 0


def _names(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


@dataclasses.dataclass
class TrainArgs:
    """Train a controller (any of the methods, see --method) on the SATYRR env.

    Several cases (--case case1,case2) or a grid (--mass 4,8 --gear 1,1.3: the product of
    the lists) and several seeds (--seeds S) train batched in one program, one output
    folder per run. Writes DIR/config.json, DIR/metrics.jsonl, DIR/checkpoints/,
    DIR/policy.npz (or DIR/RUN/policy.npz) and DIR/learning_curve.png."""

    method: str = opt("hybrid_lmc", in_words(METHOD_NAMES))
    task: str = opt("velocity", "balance, velocity, position, human or file:PATH.csv")
    case: tuple[str, ...] | None = opt(None, "physical case(s) of Table II: case1, case2, "
                                       "case3 (comma-separated for several runs)",
                                       parse=_names, metavar="CASES")
    mass: tuple[float, ...] | None = opt(None, "torso mass(es) in kg (a list makes a grid)",
                                         parse=parse_floats(None, "--mass"), metavar="KG")
    gear: tuple[float, ...] | None = opt(None, "wheel gear scale(s)",
                                         parse=parse_floats(None, "--gear"), metavar="G")
    friction: tuple[float, ...] | None = opt(None, "wheel-floor friction scale(s)",
                                             parse=parse_floats(None, "--friction"), metavar="MU")
    com: tuple[float, ...] | None = opt(None, "torso CoM rise(s) in m along the ray from the axle through it",
                                        parse=parse_floats(None, "--com"), metavar="M")
    torso_com_x: tuple[float, ...] | None = opt(
        None, "the torso CoM's forward offset from the axle-hip line in m (default: the "
        "plant's own)", parse=parse_floats(None, "--torso-com-x"), metavar="M")
    plant: str = opt("satyrr", "satyrr (the multi-body robot) or wip (the robot as eq. (1)'s "
                     "pendulum, the LQR's own model)", choices=("satyrr", "wip"))
    randomize: bool = opt(False, "domain randomization: new physical parameters at every reset")
    preset: str = opt("fast", "fast (many envs, large batches) or paper (the paper's schedule)")
    envs: int | None = opt(None, "parallel envs (preset default)")
    steps: int | None = opt(None, "env steps per run (preset default)")
    seeds: int = opt(1, "seeds trained together in one program (vmapped)")
    members: int | None = opt(None, f"ensemble size M for {_FUSED} (default {_FUSED_M})")
    sigma_h2: float | None = opt(None, f"eq. (3)'s LQR prior variance sigma_H^2 for {_FUSED} "
                                 "(default: the paper's 0.4); larger gives the ensemble more "
                                 "say", metavar="VAR")
    batch: int | None = opt(None, "minibatch per member (preset default)")
    grad_steps: int | None = opt(None, "gradient steps per iteration (preset default)")
    collect_steps: int | None = opt(None, "env steps of every env per iteration (preset "
                                    "default)")
    warmup: int | None = opt(None, "env steps collected before the first update (preset "
                             "default)")
    buffer: int | None = opt(None, "replay buffer size (transitions)")
    eval_batch: int | None = opt(None, "chunks whose evaluations run together in one "
                                 "program, each of its own chunk's actor (preset default: "
                                 "10 on a GPU, 1 on a CPU)")
    eval_in_chunk: bool = opt(False, "step each chunk's evaluation inside the following "
                              "chunks, as extra env lanes beside the training envs (the "
                              "same evaluation; its records come when it ends)")
    obs_mask: str = opt("full", "observation: full, no_history, no_torques, no_both (Table III)")
    lqr_gains: tuple[float, ...] | None = opt(None, "LQR gain K1,K2,K3,K4 (default: the paper's)",
                                              parse=parse_floats(4, "--lqr-gains"),
                                              metavar="K1,K2,K3,K4")
    reward_k: tuple[float, ...] | None = opt(None, "eq. (6)'s tracking weights K_x,K_theta "
                                             "(default: the paper's 0.1,0.1)",
                                             parse=parse_floats(2, "--reward-k"),
                                             metavar="KX,KTHETA")
    agent_selection: str = opt("all", "all (every member updates) or random_one (Algorithm 1, "
                               "one random member per iteration)")
    actor_loss_at: str = opt("own", f"{_FUSED}: the members' SAC losses act with their own "
                             "samples (own) or with eq. (3)'s executed action (fused)",
                             choices=("own", "fused"))
    prior_units: str | None = opt(None, "Hybrid LMC: units u of eq. (3)'s prior mean mu_H = "
                                  "tau_LQR / u: torque_limit (u = the wheel torque limit, "
                                  "8 N m; the default) or action (u = the residual's "
                                  "bound, 1 N m)", choices=("action", "torque_limit"))
    normalize_obs: bool = opt(False, "the networks take running-normalised observations "
                              "(the exported actor has them folded in)")
    hidden: tuple[float, ...] | None = opt(None, "hidden layer widths of the learner's actor "
                                           "and critic networks, e.g. 64,64 (default: the "
                                           "presets' 256,256)",
                                           parse=parse_floats(None, "--hidden"),
                                           metavar="H1,H2")
    target_entropy: float | None = opt(None, "SAC's target entropy (default: -action dims = -1)",
                                       metavar="H")
    alpha_max: float | None = opt(None, "upper bound on SAC's temperature alpha (default: none)",
                                  metavar="A")
    episode_time: float = opt(10.0, "episode length in s")
    seed: int = opt(0, "first seed")
    checkpoint_buffer: bool = opt(True, "include the replay buffer in checkpoints (exact resume)")
    out: str = opt("runs/train", "output directory")
    resume: str | None = opt(None, "resume the run in this directory (its config.json)")
    progress: bool | None = opt(None, "progress bar (default: on a terminal)")
    devices: int | None = opt(None, "devices to use (default: all): runs are split across "
                              "them, or each run's envs when the runs do not divide")
    layout: str = opt("auto", "how the runs use the devices: auto (runs, else envs), runs, "
                      "envs, or members (each run's ensemble members on different devices)",
                      choices=("auto", "runs", "envs", "members"))
    distributed: bool = opt(False, "join a multi-host JAX job first (jax.distributed."
                            "initialize: SLURM / Open MPI / JAX_COORDINATOR_ADDRESS); run "
                            "the same command on every host, process 0 writes the files")
    video: bool | None = opt(None, "render DIR/clip.gif at the end: the best run's policy "
                             "beside the LQR on the trial of hlmc eval --video (default: on "
                             "a GPU)")


def cmd_train(a: TrainArgs) -> int:
    from hybrid_lmc_jax.run_train import train_command

    return train_command(a)


@dataclasses.dataclass
class EvalArgs:
    """Evaluate a policy (or the LQR) on one task and physical case.

    Reports the RMSE of position, velocity and pitch (and yaw where the task commands
    yaw) against the desired values, the trials that fell, and the mean fraction of the
    episode lasted. All trials run in one batched MJX call; --engine mujoco runs the exported controller (numpy, deploy.py) in
    MuJoCo's C engine instead, a sim-to-sim check with no JAX code in the loop.

    An exported policy runs with the env settings stored in it; --task, the case,
    --lqr-gains and --episode-time override them."""

    policy: str | None = opt(None, "exported policy .npz (or 'pretrained')", metavar="NPZ")
    method: str | None = opt(None, "lqr: evaluate the LQR alone (no policy file)")
    task: str | None = opt(None, "balance, velocity, position, human or file:PATH.csv "
                           "(default: the policy's training task; velocity for lqr)")
    case: str | None = opt(None, "physical case of Table II: case1, case2 or case3 "
                           "(default: the policy's; case1 for lqr)")
    mass: tuple[float, ...] | None = opt(None, "torso mass in kg", metavar="KG",
                                         parse=parse_floats(None, "--mass"))
    gear: tuple[float, ...] | None = opt(None, "wheel gear scale", metavar="G",
                                         parse=parse_floats(None, "--gear"))
    friction: tuple[float, ...] | None = opt(None, "wheel-floor friction scale", metavar="MU",
                                             parse=parse_floats(None, "--friction"))
    com: tuple[float, ...] | None = opt(None, "torso CoM rise in m along the ray from the axle through it",
                                        metavar="M", parse=parse_floats(None, "--com"))
    torso_com_x: tuple[float, ...] | None = opt(
        None, "the torso CoM's forward offset from the axle-hip line in m (default: the "
        "plant's own)", parse=parse_floats(None, "--torso-com-x"), metavar="M")
    plant: str | None = opt(None, "satyrr or wip (default: the policy's; satyrr for lqr)",
                            choices=("satyrr", "wip"))
    trials: int = opt(5, "trials (initial lean and reference draw each)")
    lqr_gains: tuple[float, ...] | None = opt(None, "LQR gain K1,K2,K3,K4 (default: the "
                                              "policy's / the paper's)",
                                              parse=parse_floats(4, "--lqr-gains"),
                                              metavar="K1,K2,K3,K4")
    engine: str = opt("mjx", "mjx (batched, JAX) or mujoco (deploy.Controller in MuJoCo's "
                      "C engine)", choices=("mjx", "mujoco"))
    episode_time: float | None = opt(None, "episode length in s (default: the policy's; 10)")
    seed: int = opt(0, "seed of the trials (the same trials for every case)")
    ensemble_only: bool = opt(False, "BCF as its authors deploy it: the ensemble's mean alone, "
                              f"no LQR prior ({', '.join(FUSED_METHODS)})")
    json: bool = opt(False, "print one JSON object: method, task, params, trials, rmse, fell, "
                     "lasted")
    plot: str | None = opt(None, "draw position, velocity and pitch (and yaw) against the "
                           "desired values for the first trial (like the paper's Fig. 5)",
                           metavar="PNG")
    devices: int | None = opt(None, "devices to split the trials over (mjx engine; default: all)")
    video: str | None = opt(None, "render trial 0 (the --engine mujoco rollout, MuJoCo's "
                            "renderer) to a .gif (or .mp4 with PyAV installed): a camera "
                            "following the robot, x_des as a green stripe and pole, the time "
                            "and position error", metavar="GIF|MP4")
    compare: str | None = opt(None, "lqr: render the LQR on the same trial beside the "
                              "policy (with --video)", choices=("lqr",))
    video_size: tuple[float, ...] | None = opt(None, "pixels of one panel of --video "
                                               "(default 480,360)", metavar="W,H",
                                               parse=parse_floats(2, "--video-size"))
    video_fps: int = opt(25, "frames per second of --video (to the nearest control tick)")


def cmd_eval(a: EvalArgs) -> int:
    from hybrid_lmc_jax.run_eval import eval_command

    return eval_command(a)


@dataclasses.dataclass
class SweepArgs:
    """Evaluate policies on a grid of physical parameters, in one batched call.

    The grid is the product of the --mass, --gear, --friction, --com and --torso-com-x
    lists (a missing list is case 1's value), evaluated in one batched call per policy: one CSV row per
    point and policy, and heatmaps of position RMSE and
    falls over two axes (means over the others). The grid's values are data: any grid of
    the same size reuses one compilation."""

    policy: tuple[str, ...] | None = opt(None, "exported policy .npz file(s), comma-separated",
                                         parse=_names, metavar="NPZ[,NPZ...]", repeat=True)
    method: str | None = opt(None, "lqr: sweep the LQR alone (no policy file)")
    task: str | None = opt(None, "balance, velocity, position, human or file:PATH.csv "
                           "(default: the policies' training task; velocity for lqr)")
    mass: tuple[float, ...] | None = opt(None, "torso masses in kg", metavar="KG,...",
                                         parse=parse_floats(None, "--mass"))
    gear: tuple[float, ...] | None = opt(None, "wheel gear scales", metavar="G,...",
                                         parse=parse_floats(None, "--gear"))
    friction: tuple[float, ...] | None = opt(None, "wheel-floor friction scales",
                                             metavar="MU,...",
                                             parse=parse_floats(None, "--friction"))
    com: tuple[float, ...] | None = opt(None, "torso CoM shifts in m", metavar="M,...",
                                        parse=parse_floats(None, "--com"))
    torso_com_x: tuple[float, ...] | None = opt(
        None, "torso CoM forward offsets from the axle-hip line in m (default: the plant's)",
        parse=parse_floats(None, "--torso-com-x"), metavar="M,...")
    plant: str | None = opt(None, "satyrr or wip (default: the policy's; satyrr for lqr)",
                            choices=("satyrr", "wip"))
    trials: int = opt(5, "trials per grid point (the same trials at every point)")
    lqr_gains: tuple[float, ...] | None = opt(None, "LQR gain K1,K2,K3,K4",
                                              parse=parse_floats(4, "--lqr-gains"),
                                              metavar="K1,K2,K3,K4")
    episode_time: float | None = opt(None, "episode length in s (default: the policy's; 10)")
    seed: int = opt(0, "seed of the trials")
    ensemble_only: bool = opt(False, f"evaluate {_FUSED} with the ensemble's mean alone")
    axes: tuple[str, ...] | None = opt(None, "the two heatmap axes, e.g. mass,gear (default: "
                                       "the first two swept)", parse=_names, metavar="X,Y")
    out: str | None = opt(None, "write the CSV here (columns policy, method, mass, gear, "
                          "friction, com, trials, rmse_*, fell, lasted)", metavar="CSV")
    plot: str | None = opt(None, "write the heatmaps here", metavar="PNG")
    json: bool = opt(False, "print one JSON object with every row")
    devices: int | None = opt(None, "devices to split the grid points x trials over "
                              "(default: all)")


def cmd_sweep(a: SweepArgs) -> int:
    from hybrid_lmc_jax.run_eval import sweep_command

    return sweep_command(a)


@dataclasses.dataclass
class ExportArgs:
    """Export a trained policy from a training directory to one .npz.

    The directory is one that `hlmc train` wrote (config.json + checkpoints/): the latest
    checkpoint's actor of one run goes into one .npz that deploy.py runs with numpy
    alone."""

    checkpoint_dir: str = opt(None, "training directory (with config.json and checkpoints/)",
                              positional=True, metavar="CHECKPOINT_DIR")
    out: str | None = opt(None, "policy file to write (.npz)", metavar="NPZ")
    run: str | None = opt(None, "which run of a batched training (default: the only one)")
    select: str = opt("best", "which actor of the latest checkpoint: best (of the "
                      "evaluations during training, the paper's 'best model'; final when "
                      "none ran) or final", choices=("best", "final"))


def cmd_export(a: ExportArgs) -> int:
    from hybrid_lmc_jax.run_eval import export_command

    return export_command(a)


@dataclasses.dataclass
class InfoArgs:
    """Versions, JAX devices, and what a policy file holds.

    Versions of python, jax, jaxlib, mujoco, mujoco-mjx, brax, flax, optax, control and
    hybrid_lmc_jax; with a policy file (hlmc info NPZ): method, members, observation mask, action scale, LQR
    gains, sigma_H^2, training summary, golden vectors and format version."""

    policy: str | None = opt(None, "a policy .npz to describe (or 'pretrained')", metavar="NPZ",
                             positional=True)
    json: bool = opt(False, "print one JSON object")


def cmd_info(a: InfoArgs) -> int:
    from hybrid_lmc_jax.run_eval import info_command

    return info_command(a)


@dataclasses.dataclass
class BenchArgs:
    """Measure this machine's first device: physics and env steps/s against a bare
    two-wheel reference, ensemble updates/s, time to target of hybrid_lmc, brax's SAC
    against ours, and peak memory of training (on request: scaling over devices, and
    `make train` on the CPU as a newcomer runs it). Writes DIR/bench.json and DIR/bench.md
    after every section; sections not run are kept from DIR/bench.json, and bench.md's
    "## Changes" section is kept verbatim. Sections can run as separate commands (each
    has its own time budget)."""

    quick: bool = opt(False, "tiny sizes (a CPU smoke run); default folder "
                      "experiments/results/quick")
    sections: str = opt("1,2,3,4,5", "sections to run: 1 physics, 2 updates, 3 time to "
                        "target, 4 brax peer, 5 memory, 6 scaling over --devices (run it "
                        "on a several-GPU machine), 7 newcomer (make train on this "
                        "machine's CPU, ~8 min on 2 cores)", metavar="LIST")
    out_dir: str | None = opt(None, "output folder (default experiments/results)",
                              metavar="DIR")
    reps: int = opt(3, "timed repetitions per measurement (the median is reported)")
    devices: int | None = opt(None, "devices to use (recorded; at most the available "
                              "ones; default 1)")
    budget: float | None = opt(None, "seconds per section instead of each section's default "
                               "(checked between measurements)", metavar="S")
    steps: int | None = opt(None, "env-step budget of the training runs of sections 3 and 4")
    train: str | None = opt(None, "TrainConfig overrides for sections 3-5, e.g. "
                            "num_envs=2048,batch_size=1024,hidden=256x256; SAC's lr, "
                            "init_alpha, gamma, polyak, reward_scale; critic_dtype and "
                            "flat_updates=true (section 2 too); eq. "
                            "(6)'s reward_k=KXxKTHETA; and "
                            "solver_iterations=N and ls_iterations=N, which section 1's "
                            "env and reference "
                            "also take", metavar="K=V,...")


def cmd_bench(a: BenchArgs) -> int:
    from hybrid_lmc_jax.bench import BenchError, options, run_bench

    try:
        doc = run_bench(options(**dataclasses.asdict(a)))
    except BenchError as e:
        raise UserError(str(e)) from None
    failed = [k for k, s in doc["sections"].items()
              if not s.get("carried_over") and s.get("status") == "error"]
    return 1 if failed else 0


COMMANDS = {
    "lqr": (LqrArgs, cmd_lqr),
    "train": (TrainArgs, cmd_train),
    "eval": (EvalArgs, cmd_eval),
    "sweep": (SweepArgs, cmd_sweep),
    "export": (ExportArgs, cmd_export),
    "info": (InfoArgs, cmd_info),
    "bench": (BenchArgs, cmd_bench),
}


def main(argv: list[str] | None = None) -> int:
    return run_cli("hlmc", "Hybrid LMC for the wheeled humanoid SATYRR (MuJoCo MJX).",
                   COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())

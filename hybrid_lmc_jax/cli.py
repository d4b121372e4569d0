"""The ``hlmc`` command. Each subcommand is a dataclass of options (help on every field)
and a function; see :mod:`hybrid_lmc_jax.cliutil` for the parsing rules."""

from __future__ import annotations

import dataclasses
import json
import sys

from hybrid_lmc_jax.cliutil import UserError, opt, parse_floats, run_cli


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
    """Train a controller (any of the seven methods) on the SATYRR env.

    Several cases (--case case1,case2) or a grid (--mass 4,8 --gear 1,1.3: the product of
    the lists) and several seeds (--seeds S) train batched in one program, one output
    folder per run. Writes DIR/config.json, DIR/metrics.jsonl, DIR/checkpoints/,
    DIR/policy.npz (or DIR/RUN/policy.npz) and DIR/learning_curve.png."""

    method: str = opt("hybrid_lmc", "lqr, ddpg, sac, ddpg_lqr, sac_lqr, bcf or hybrid_lmc")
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
    com: tuple[float, ...] | None = opt(None, "torso CoM shift(s) in m along its vertical axis",
                                        parse=parse_floats(None, "--com"), metavar="M")
    randomize: bool = opt(False, "domain randomization: new physical parameters at every reset")
    preset: str = opt("fast", "fast (many envs, large batches) or paper (the paper's schedule)")
    envs: int | None = opt(None, "parallel envs (preset default)")
    steps: int | None = opt(None, "env steps per run (preset default)")
    seeds: int = opt(1, "seeds trained together in one program (vmapped)")
    members: int | None = opt(None, "ensemble size M for bcf / hybrid_lmc (default 10)")
    batch: int | None = opt(None, "minibatch per member (preset default)")
    grad_steps: int | None = opt(None, "gradient steps per iteration (preset default)")
    buffer: int | None = opt(None, "replay buffer size (transitions)")
    obs_mask: str = opt("full", "observation: full, no_history, no_torques, no_both (Table III)")
    lqr_gains: tuple[float, ...] | None = opt(None, "LQR gain K1,K2,K3,K4 (default: the paper's)",
                                              parse=parse_floats(4, "--lqr-gains"),
                                              metavar="K1,K2,K3,K4")
    agent_selection: str = opt("all", "all (every member updates) or random_one (Algorithm 1, "
                               "one random member per iteration)")
    episode_time: float = opt(10.0, "episode length in s")
    seed: int = opt(0, "first seed")
    checkpoint_buffer: bool = opt(True, "include the replay buffer in checkpoints (exact resume)")
    out: str = opt("runs/train", "output directory")
    resume: str | None = opt(None, "resume the run in this directory (its config.json)")
    progress: bool | None = opt(None, "progress bar (default: on a terminal)")


def cmd_train(a: TrainArgs) -> int:
    from hybrid_lmc_jax.run_train import train_command

    return train_command(a)


COMMANDS = {
    "lqr": (LqrArgs, cmd_lqr),
    "train": (TrainArgs, cmd_train),
}


def main(argv: list[str] | None = None) -> int:
    return run_cli("hlmc", "Hybrid LMC for the wheeled humanoid SATYRR (MuJoCo MJX).",
                   COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())

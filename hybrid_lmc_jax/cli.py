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


COMMANDS = {
    "lqr": (LqrArgs, cmd_lqr),
}


def main(argv: list[str] | None = None) -> int:
    return run_cli("hlmc", "Hybrid LMC for the wheeled humanoid SATYRR (MuJoCo MJX).",
                   COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())

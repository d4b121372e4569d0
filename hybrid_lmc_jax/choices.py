"""Turning command-line choices into validated objects (one clear error line each)."""

from __future__ import annotations

import itertools

from hybrid_lmc_jax.cliutil import UserError
from hybrid_lmc_jax.robot import PhysicalParams, get_case


def physical_cases(case=None, mass=None, gear=None, friction=None, com=None,
                   allow_many: bool = True) -> list[tuple[str, PhysicalParams]]:
    """(name, params) for --case LIST or the grid product of --mass/--gear/--friction/--com
    lists (missing lists: case 1's value). Empty list: nothing given."""
    grid = (mass, gear, friction, com)
    if case and any(g is not None for g in grid):
        raise UserError("give either --case or --mass/--gear/--friction/--com, not both")
    try:
        if case:
            out = [(get_case(c).as_tuple(), c.strip().lower()) for c in case]
            cases = [(name, PhysicalParams(*vals)) for vals, name in out]
        elif any(g is not None for g in grid):
            base = PhysicalParams()
            lists = [g if g is not None else (d,) for g, d in zip(grid, base.as_tuple(), strict=True)]
            cases = [(f"m{m:g}_g{g:g}_f{f:g}_c{c:g}", PhysicalParams(m, g, f, c))
                     for m, g, f, c in itertools.product(*lists)]
        else:
            return []
    except ValueError as e:
        raise UserError(str(e)) from None
    if not allow_many and len(cases) > 1:
        raise UserError("this command takes one physical case; use `hlmc sweep` for a grid")
    return cases


def check_task(task: str, episode_time: float = 10.0):
    from hybrid_lmc_jax.envs import make_task

    try:
        return make_task(task, episode_time)
    except ValueError as e:
        raise UserError(str(e)) from None


def check_method(name: str):
    from hybrid_lmc_jax.methods import get_method

    try:
        return get_method(name)
    except ValueError as e:
        raise UserError(str(e)) from None

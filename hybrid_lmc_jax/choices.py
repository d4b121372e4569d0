"""Turning command-line choices into validated objects (one clear error line each)."""

from __future__ import annotations

import dataclasses
import itertools

from hybrid_lmc_jax.cliutil import UserError
from hybrid_lmc_jax.robot import PhysicalParams, get_case, nominal


def physical_cases(case=None, mass=None, gear=None, friction=None, com=None,
                   allow_many: bool = True, torso_com_x=None, plant: str = "satyrr"
                   ) -> list[tuple[str, PhysicalParams]]:
    """(name, params) for --case LIST or the grid product of --mass/--gear/--friction/--com/
    --torso-com-x lists (missing lists: the plant's case 1 value) on ``plant``. Empty
    list: nothing given. ``--torso-com-x`` also applies to the cases of --case."""
    grid = (mass, gear, friction, com)
    if case and any(g is not None for g in grid):
        raise UserError("give either --case or --mass/--gear/--friction/--com, not both")
    try:
        if case:
            xs = torso_com_x if torso_com_x is not None else (None,)
            cases = []
            for c, x in itertools.product(case, xs):
                p = get_case(c, plant)
                name = c.strip().lower()
                if x is not None:
                    p, name = dataclasses.replace(p, torso_com_x=x), f"{name}_tcx{x:g}"
                cases.append((name if len(xs) > 1 else c.strip().lower(), p))
        elif any(g is not None for g in grid + (torso_com_x,)):
            base = nominal(plant)
            lists = [g if g is not None else (d,)
                     for g, d in zip(grid + (torso_com_x,), base.as_tuple(), strict=True)]
            cases = [(_grid_name(vals, torso_com_x is not None), PhysicalParams(*vals))
                     for vals in itertools.product(*lists)]
        else:
            return []
    except ValueError as e:
        raise UserError(str(e)) from None
    if not allow_many and len(cases) > 1:
        raise UserError("this command takes one physical case; use `hlmc sweep` for a grid")
    return cases


def _grid_name(vals, with_x: bool) -> str:
    m, g, f, c, x = vals
    return f"m{m:g}_g{g:g}_f{f:g}_c{c:g}" + (f"_tcx{x:g}" if with_x else "")


def check_plant(plant: str) -> str:
    from hybrid_lmc_jax.robot import PLANTS

    if plant not in PLANTS:
        raise UserError(f"unknown plant {plant!r}; choose one of {', '.join(PLANTS)}")
    return plant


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

"""SATYRR: Table I/II parameters, its two plants' MJCF, and batched MJX models."""

from hybrid_lmc_jax.robot.model import Measurement, Satyrr, default_robot, mjx
from hybrid_lmc_jax.robot.options import PLANTS, SimOptions
from hybrid_lmc_jax.robot.params import (
    AXES,
    CASES,
    RANGES,
    ParamBatch,
    ParamRanges,
    PhysicalParams,
    get_case,
    nominal,
    nominal_batch,
    stack_params,
)
from hybrid_lmc_jax.robot.satyrr import satyrr_mjcf
from hybrid_lmc_jax.robot.wip_plant import wip_mjcf

__all__ = [
    "AXES",
    "CASES",
    "PLANTS",
    "RANGES",
    "Measurement",
    "ParamBatch",
    "ParamRanges",
    "PhysicalParams",
    "Satyrr",
    "SimOptions",
    "default_robot",
    "get_case",
    "mjx",
    "nominal",
    "nominal_batch",
    "satyrr_mjcf",
    "stack_params",
    "wip_mjcf",
]

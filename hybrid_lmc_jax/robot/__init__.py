"""SATYRR: Table I/II parameters, its MJCF, and batched MJX models."""

from hybrid_lmc_jax.robot.model import Measurement, Satyrr, default_robot, mjx
from hybrid_lmc_jax.robot.params import (
    CASES,
    RANGES,
    ParamBatch,
    PhysicalParams,
    get_case,
    nominal_batch,
    stack_params,
)
from hybrid_lmc_jax.robot.satyrr import SimOptions, satyrr_mjcf

__all__ = [
    "CASES",
    "RANGES",
    "Measurement",
    "ParamBatch",
    "PhysicalParams",
    "Satyrr",
    "SimOptions",
    "default_robot",
    "get_case",
    "mjx",
    "nominal_batch",
    "satyrr_mjcf",
    "stack_params",
]

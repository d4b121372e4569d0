"""The SATYRR environment (brax API): observation, reward eq. (6), tasks, randomization."""

from brax import envs as _brax_envs

from hybrid_lmc_jax.envs.observation import MASKS, OBS_NAMES, full_observation, mask_indices
from hybrid_lmc_jax.envs.references import TASK_NAMES, Reference, Task, make_task
from hybrid_lmc_jax.envs.reward import REWARD_K, reward_eq6
from hybrid_lmc_jax.envs.satyrr_env import EnvConfig, ParamRanges, SatyrrEnv

_brax_envs.register_environment("satyrr", SatyrrEnv)

__all__ = [
    "MASKS", "OBS_NAMES", "REWARD_K", "TASK_NAMES", "EnvConfig", "ParamRanges", "Reference",
    "SatyrrEnv", "Task", "full_observation", "make_task", "mask_indices", "reward_eq6",
]

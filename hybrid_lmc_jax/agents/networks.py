"""Actor and critic networks of the single RL policies pi_m (Section III-A "Training Details").

Every policy is the paper's 3-layer MLP (Dense-relu-Dense-relu-Dense) on the observation
s (15 numbers in the full setting). Actions live in normalized units in [-1, 1]: the
Gaussian policies are pre-tanh Gaussians N(mu, sigma^2) whose samples are squashed by tanh
(SAC, Haarnoja et al. 2018, appendix C), the deterministic policy applies tanh directly.

Parameter names are part of the deployment contract: a numpy-only controller reads
``params['params']['Dense_i']['kernel' | 'bias']`` for i = 0, 1, 2 of an actor, with
kernels of shape (in, out) and ``y = relu(x @ kernel + bias)`` for the hidden layers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0
_LOG2 = 0.6931471805599453
_LOG_SQRT_2PI = 0.9189385332046727


COMPUTE_DTYPES = {"float32": None, "bfloat16": jnp.bfloat16}


def compute_dtype(name: str) -> Any:
    """The flax ``dtype`` of a compute-dtype name ("float32" -> None: the inputs' dtype)."""
    if name not in COMPUTE_DTYPES:
        raise ValueError(f"unknown compute dtype {name!r}; choose one of "
                         f"{', '.join(COMPUTE_DTYPES)}")
    return COMPUTE_DTYPES[name]


def _mlp(x: jax.Array, hidden: Sequence[int], out_dim: int, dtype: Any = None) -> jax.Array:
    """Dense-relu-...-Dense, to be called inside an ``@nn.compact`` method.

    The layers belong to the calling module, so they are named Dense_0 ... Dense_{len(hidden)}.
    ``dtype`` (e.g. bfloat16) is the matmuls' compute dtype; parameters stay float32 and
    the output is returned as float32.
    """
    for h in hidden:
        x = nn.relu(nn.Dense(h, dtype=dtype)(x))
    return nn.Dense(out_dim, dtype=dtype)(x).astype(jnp.float32)


class GaussianActor(nn.Module):
    """pi_m(a|s): obs (..., obs_dim) -> (mu, log_std), each (..., act_dim), pre-tanh.

    The last layer outputs 2 * act_dim numbers, split as [mu | log_std]; log_std is
    clipped to [LOG_STD_MIN, LOG_STD_MAX] = [-5, 2].
    """

    act_dim: int
    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = _mlp(obs, self.hidden, 2 * self.act_dim)
        mu, log_std = jnp.split(out, 2, axis=-1)
        return mu, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class DeterministicActor(nn.Module):
    """mu(s) of DDPG: obs (..., obs_dim) -> tanh(MLP(obs)) in [-1, 1]^act_dim."""

    act_dim: int
    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jnp.tanh(_mlp(obs, self.hidden, self.act_dim))


class QNetwork(nn.Module):
    """One Q(s, a): concat(obs, act) -> MLP -> scalar, shape (...). ``dtype``: the
    matmuls' compute dtype (None: float32), see :func:`_mlp`."""

    hidden: Sequence[int] = (256, 256)
    dtype: Any = None

    @nn.compact
    def __call__(self, obs: jax.Array, act: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, act], axis=-1)
        return _mlp(x, self.hidden, 1, self.dtype)[..., 0]


class Critic(nn.Module):
    """n_critics independent Q networks (twin critics of SAC, n_critics=1 for DDPG).

    obs (..., obs_dim), act (..., act_dim) -> Q values (..., n_critics). Parameters carry a
    leading axis n_critics (``nn.vmap`` over one QNetwork, each with its own init).
    """

    hidden: Sequence[int] = (256, 256)
    n_critics: int = 2
    dtype: Any = None

    @nn.compact
    def __call__(self, obs: jax.Array, act: jax.Array) -> jax.Array:
        qs = nn.vmap(
            QNetwork,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=-1,
            axis_size=self.n_critics,
        )
        return qs(self.hidden, self.dtype)(obs, act)


def gaussian_moments(actor: GaussianActor, params, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pre-tanh mean and variance (mu_pi_m, sigma^2_pi_m) of one policy, as used by eqs. (4)-(5).

    obs (..., obs_dim) -> mu (..., act_dim), var = exp(2 log_std) (..., act_dim).
    """
    mu, log_std = actor.apply(params, obs)
    return mu, jnp.exp(2.0 * log_std)


def log_one_minus_tanh_sq(u: jax.Array) -> jax.Array:
    """log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), finite for any u."""
    return 2.0 * (_LOG2 - u - jax.nn.softplus(-2.0 * u))


def tanh_gaussian_log_prob(u: jax.Array, mu: jax.Array, log_std: jax.Array) -> jax.Array:
    """log density of a = tanh(u) for u ~ N(mu, exp(log_std)^2), summed over the last axis.

    log p(a) = sum_i [log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2)]  (SAC, eq. (21)).
    All arguments (..., act_dim); returns (...).
    """
    z = (u - mu) * jnp.exp(-log_std)
    normal_logpdf = -0.5 * z * z - log_std - _LOG_SQRT_2PI
    return jnp.sum(normal_logpdf - log_one_minus_tanh_sq(u), axis=-1)


def sample_tanh_gaussian(
    mu: jax.Array, log_std: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterized a = tanh(mu + sigma * eps), eps ~ N(0, I); returns (a, log p(a)).

    mu, log_std (..., act_dim) -> a (..., act_dim) in (-1, 1), log_prob (...).
    """
    u = mu + jnp.exp(log_std) * jax.random.normal(key, mu.shape, mu.dtype)
    return jnp.tanh(u), tanh_gaussian_log_prob(u, mu, log_std)

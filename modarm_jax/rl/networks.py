"""Q-network (flax linen) of the paper: C, T and O each through one dense layer, concatenated,
then three dense layers (ReLU between them), one Q-value per module (action)."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = ["QNetwork", "network_from_params"]


class QNetwork(nn.Module):
    """Q(s, .) for one unbatched or a batched observation.

    Inputs: config [..., Nmax] int (-1 padded; one-hot over num_modules, -1 -> all zeros),
    task [..., 6] float, occupancy [..., 8, 8, 4] bool. Output [..., num_modules] float32.
    embed: width of each input layer; hidden: width of the two hidden layers after the concat.
    """

    num_modules: int
    hidden: int = 128
    embed: int = 64

    @nn.compact
    def __call__(self, config: jax.Array, task: jax.Array, occupancy: jax.Array) -> jax.Array:
        batch = config.shape[:-1]
        c = jax.nn.one_hot(config, self.num_modules, dtype=jnp.float32).reshape(*batch, -1)
        o = occupancy.astype(jnp.float32).reshape(*batch, -1)
        t = task.astype(jnp.float32)
        c = nn.relu(nn.Dense(self.embed, name="embed_config")(c))
        t = nn.relu(nn.Dense(self.embed, name="embed_task")(t))
        o = nn.relu(nn.Dense(self.embed, name="embed_occupancy")(o))
        x = jnp.concatenate([c, t, o], axis=-1)
        x = nn.relu(nn.Dense(self.hidden, name="hidden_0")(x))
        x = nn.relu(nn.Dense(self.hidden, name="hidden_1")(x))
        return nn.Dense(self.num_modules, name="q")(x)


def network_from_params(params) -> QNetwork:
    """Rebuild the QNetwork definition (widths, num_modules) from its parameter shapes."""
    p = params["params"] if "params" in params else params
    return QNetwork(
        num_modules=int(p["q"]["kernel"].shape[-1]),
        hidden=int(p["hidden_0"]["kernel"].shape[-1]),
        embed=int(p["embed_task"]["kernel"].shape[-1]),
    )

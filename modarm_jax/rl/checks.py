"""Range checks of the training settings (TrainConfig fields, HParams and EnvParams numbers),
shared by the training entry points and the sweep grids: each raises a ModarmError naming the
field and the value, before anything compiles."""

from __future__ import annotations

import numpy as np

from modarm_jax.errors import ConfigError, ModarmError
from modarm_jax.host import check_int, check_number, check_numbers
from modarm_jax.rl import dqn

__all__ = ["HPARAM_RANGES", "ENV_RANGES", "check_train_field", "check_hparam"]


def check_train_field(name: str, value) -> None:
    """One TrainConfig field checked (ConfigError naming it and the value): algo one of
    dqn.ALGOS, max_grad_norm None or a finite number > 0, every other field an integer >= 1
    (learning_starts >= 0)."""
    if name == "algo":
        if value not in dqn.ALGOS:
            raise ConfigError(f"algo: unknown algo {value!r}; choose from {list(dqn.ALGOS)}")
    elif name == "max_grad_norm":
        if value is not None:
            check_number(name, value, 0.0, None, ConfigError, lo_open=True)
    else:
        check_int(name, value, 0 if name == "learning_starts" else 1, error=ConfigError)


# the range of each HParams number: (lo, hi); the learning rate and priority_eps are > 0
HPARAM_RANGES = {"learning_rate": (0.0, None), "gamma": (0.0, 1.0), "alpha": (0.0, None),
                 "beta": (0.0, 1.0), "eps_start": (0.0, 1.0), "eps_end": (0.0, 1.0),
                 "eps_decay": (0.0, None), "priority_eps": (0.0, None)}  # fmt: skip
# the range of each EnvParams number (the rewards: any finite number); tolerances are > 0
ENV_RANGES = {"eps_p": (0.0, None), "eps_n": (0.0, 2.0), "w_j": (0.0, None), "w_m": (0.0, None),
              "p_o": (0.0, 1.0), "fail_cost": (0.0, None), "reach_reward": (None, None),
              "fail_reward": (None, None)}  # fmt: skip
_OPEN = ("learning_rate", "priority_eps", "eps_p", "eps_n")


def check_hparam(
    name: str, value, field: str | None = None, error: type[ModarmError] = ConfigError
) -> np.ndarray:
    """One HParams or EnvParams number (or an array of them, for vmapped sweeps) checked
    against HPARAM_RANGES / ENV_RANGES: finite, in range (`error` naming `field`, default the
    name, and the value)."""
    lo, hi = HPARAM_RANGES[name] if name in HPARAM_RANGES else ENV_RANGES[name]
    return check_numbers(field or name, value, lo, hi, error, lo_open=name in _OPEN)

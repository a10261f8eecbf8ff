"""NumPy generators seeded by JAX keys, shared by `falsify` and `estimators` (a module of its
own, so that neither imports the other for it)."""

from __future__ import annotations

import jax
import numpy as np


def rng(key) -> np.random.Generator:
    """A NumPy generator seeded by a JAX PRNG key (the key decides every draw; NumPy draws on
    the host need no compilation for each new shape, which jax.random would)."""
    data = jax.random.key_data(key) if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    return np.random.default_rng([int(v) for v in np.asarray(data, np.uint32).ravel()])

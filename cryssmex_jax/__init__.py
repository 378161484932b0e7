"""cryssmex_jax: CrySSMEx (Jacobsson 2006) compiled with JAX."""

from cryssmex_jax._predict import *  # noqa: F403  (prediction / uncertainty API)

"""cryssmex_jax."""

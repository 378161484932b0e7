"""Helpers shared by the tests of experiments and cryssmex_jax (a package; ``tests/`` is on
sys.path through ``tests/conftest.py``): ``support.machines`` (hand-made machines and a slow
reference forward pass), ``support.cli`` (the CLI in a real subprocess)."""

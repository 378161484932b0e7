"""The package's error types: both are ``ValueError`` subclasses with one-line messages that name
the bad key or value, so an application can catch them and re-extract or print the line."""

from __future__ import annotations

__all__ = ["InputError", "MachineError"]


class MachineError(ValueError):
    """A machine (its JSON document or its arrays) is malformed: a missing or unknown key, a
    wrong shape, an index out of range, a non-finite vector, a cycle in the quantizer."""


class InputError(ValueError):
    """A query the machine cannot answer: an input symbol it never observed, a state id it does
    not have, a state vector whose squared distances float32 cannot represent."""

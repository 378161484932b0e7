"""Prediction and action uncertainty with an extracted machine (filled in by the active-learning work)."""

__all__: list[str] = []

"""Independent references the compiled kernels are tested against (no import of the packages)."""

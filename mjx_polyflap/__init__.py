"""mjx_polyflap."""

"""cc_rl."""

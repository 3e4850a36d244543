"""streamprim.sim."""

"""streamprim.stages."""

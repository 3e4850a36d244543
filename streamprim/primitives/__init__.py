"""streamprim.primitives."""

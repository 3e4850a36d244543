"""streamprim.publish."""

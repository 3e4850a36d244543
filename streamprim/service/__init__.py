"""streamprim.service."""

"""FASTRAK driver (placeholder until the codec lands)."""

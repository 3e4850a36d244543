"""Shipped resources: the default primitive model (with its model card) and the MJCF humanoid.

Installed as ``streamprim.models``; locate files with :func:`streamprim.resources.model_path`.
"""

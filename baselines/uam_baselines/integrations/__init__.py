"""Adapters of the ``uam`` environments for other libraries (RLlib)."""

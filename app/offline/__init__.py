"""Offline evaluation of checkpoints on held-out episodes (torch).

The web process never imports the torch-using modules of this package.
"""

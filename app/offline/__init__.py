"""Offline evaluation of checkpoints on held-out episodes (torch).

The web process never imports this package's torch-using modules; it runs them in a worker
subprocess (``python -m app.offline.run_job``).
"""

"""Running offline jobs: backends (local subprocesses, Ray) and the worker loop.

Nothing here imports torch: each job runs ``python -m app.offline.run_job`` in a process
of its own, so a crash, a timeout or a runaway allocation ends that process only.
"""

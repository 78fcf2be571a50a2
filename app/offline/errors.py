"""Errors of offline evaluation. Every error a user can cause is an ``OfflineError``::

    OfflineError                      anything this package refuses, with a one-line message
    ├── CheckpointError               a checkpoint that cannot be used
    │   ├── UnsafeCheckpointError     needs arbitrary unpickling (payload pickle, dill workspace)
    │   ├── TruncatedCheckpointError  the file ends early or its header is corrupt
    │   ├── CheckpointMismatchError   the weights are not what the metadata claims (shapes)
    │   └── UnknownLayoutError        a file we can read but whose layout we do not recognise
    ├── DatasetError                  a dataset that cannot be read
    │   ├── UnknownDatasetFormatError neither LeRobot v3 nor ACT episode_N.hdf5
    │   └── MissingColumnsError       a feature the checkpoint or the reader needs is absent
    └── EvaluationError               a valid checkpoint and dataset that cannot be evaluated
        ├── IncompatibleDatasetError  shapes of the data differ from the checkpoint's I/O spec
        ├── TrainingEpisodesError     the chosen episodes were used to train the checkpoint
        ├── RunnerError               a worker environment's runner failed or broke the protocol
        └── DeviceError               a device name that is none, or one the machine lacks
    WorkerEnvironmentError            a worker environment that is missing, stale or broken

The messages say what to do; callers (CLI, job runner) print ``str(error)`` as one line.
"""

from __future__ import annotations


class OfflineError(Exception):
    """Base of every error offline evaluation raises on purpose."""


class CheckpointError(OfflineError):
    """A checkpoint that cannot be used."""


class UnsafeCheckpointError(CheckpointError):
    """A checkpoint that could only be read by running arbitrary pickled code."""


class TruncatedCheckpointError(CheckpointError):
    """A checkpoint file that ends early or whose header is corrupt."""


class CheckpointMismatchError(CheckpointError):
    """Weights whose shapes contradict the checkpoint's own config."""


class UnknownLayoutError(CheckpointError):
    """A readable checkpoint whose layout is none we recognise."""


class DatasetError(OfflineError):
    """A dataset that cannot be read."""


class UnknownDatasetFormatError(DatasetError):
    """A directory that is neither a LeRobot v3 dataset nor ACT episode files."""


class MissingColumnsError(DatasetError):
    """A dataset without a feature the reader or the checkpoint needs."""


class EvaluationError(OfflineError):
    """A checkpoint and dataset that cannot be evaluated together."""


class IncompatibleDatasetError(EvaluationError):
    """Data whose shapes differ from the checkpoint's I/O spec."""


class TrainingEpisodesError(EvaluationError):
    """Episodes the checkpoint was trained on, chosen without allowing them."""


class RunnerError(EvaluationError):
    """A worker environment's runner failed, died, or broke the protocol."""


class DeviceError(EvaluationError):
    """``--device`` names no device, or one this machine (or Ray node) lacks."""


class WorkerEnvironmentError(OfflineError):
    """A worker environment that is missing, stale or broken; the message names the repair."""

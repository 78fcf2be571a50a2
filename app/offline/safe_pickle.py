"""A restricted unpickler for ``dataset_stats.pkl``: numpy arrays and plain builtins only.

Pickle runs whatever callables a file names; this unpickler resolves only the handful of
globals numpy needs to rebuild arrays, so a payload fails at ``find_class`` before running.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

from app.offline.errors import TruncatedCheckpointError, UnsafeCheckpointError

# numpy moved its internals from numpy.core to numpy._core in 2.0; files from either work.
_NUMPY_GLOBALS = {
    (module, name)
    for module in ("numpy.core.multiarray", "numpy._core.multiarray")
    for name in ("_reconstruct", "scalar")
} | {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
}
_BUILTIN_GLOBALS = {("builtins", n) for n in ("set", "frozenset", "complex", "slice", "bytearray")}
# Protocol 2 writes bytes as _codecs.encode(text, "latin1"): a pure function.
_ALLOWED = _NUMPY_GLOBALS | _BUILTIN_GLOBALS | {("_codecs", "encode")}


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves only allow-listed globals; everything else raises."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _ALLOWED:
            raise UnsafeCheckpointError(
                f"refused to unpickle {module}.{name}: only numpy arrays and builtins are "
                "allowed in statistics pickles; export the stats to normalization.json instead"
            )
        return super().find_class(module, name)

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafeCheckpointError("refused a pickle with persistent ids (not a stats file)")


def safe_load_pickle(path: str | Path) -> Any:
    """Unpickle a statistics file with numpy arrays and builtins only; refuse anything else."""
    data = Path(path).read_bytes()
    try:
        return _RestrictedUnpickler(io.BytesIO(data)).load()
    except UnsafeCheckpointError as error:
        raise UnsafeCheckpointError(f"{Path(path).name}: {error}") from None
    except (EOFError, pickle.UnpicklingError, ValueError, TypeError) as error:
        raise TruncatedCheckpointError(f"{path} is not a complete pickle: {error}") from error

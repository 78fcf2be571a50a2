"""Parquet list and binary columns as numpy arrays, without Python loops."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.offline.errors import DatasetError


def column_array(column: Any, shape: list[int]) -> np.ndarray:
    """A (possibly nested) list column -> (rows, *shape) numpy array, without Python loops."""
    import pyarrow as pa

    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    rows = len(array)
    if pa.types.is_fixed_size_binary(array.type) or pa.types.is_binary(array.type):
        return binary_array(array, shape)
    while (
        pa.types.is_list(array.type)
        or pa.types.is_fixed_size_list(array.type)
        or pa.types.is_large_list(array.type)
    ):
        array = array.flatten()
    if pa.types.is_struct(array.type):
        raise DatasetError(
            f"a column holds {array.type}, but meta/info.json declares plain values of shape {shape}"
        )
    values = array.to_numpy(zero_copy_only=False)
    per_row = int(np.prod(shape))
    if values.size != rows * per_row:
        raise DatasetError(
            f"column {column!r:.40} has {values.size} values, expected {rows}x{shape}"
        )
    dtype = np.uint8 if values.dtype == np.uint8 else np.float32
    return values.astype(dtype, copy=False).reshape(rows, *shape)


def binary_array(array: Any, shape: list[int]) -> np.ndarray:
    """One binary value of raw uint8 pixels per row -> (rows, *shape), read in place."""
    import pyarrow as pa

    per_row, rows = int(np.prod(shape)), len(array)
    if pa.types.is_fixed_size_binary(array.type):
        sizes = np.array([array.type.byte_width])
        start, stop = array.offset * per_row, (array.offset + rows) * per_row
        data = array.buffers()[1]
    else:
        offsets = np.frombuffer(array.buffers()[1], np.int32)[
            array.offset : array.offset + rows + 1
        ]
        sizes = np.diff(offsets)
        start, stop, data = int(offsets[0]), int(offsets[-1]), array.buffers()[2]
    if np.any(sizes != per_row):
        raise DatasetError(f"binary pixel values are not all {per_row} bytes (shape {shape})")
    return np.frombuffer(data, np.uint8)[start:stop].reshape(rows, *shape)

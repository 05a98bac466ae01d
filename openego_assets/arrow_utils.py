"""Arrow <-> NumPy helpers shared by the warehouse, the API and training."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc


def _is_list(t: pa.DataType) -> bool:
    return pa.types.is_list(t) or pa.types.is_fixed_size_list(t) or pa.types.is_large_list(t)


def fixed_to_numpy(col: pa.ChunkedArray | pa.Array, shape: tuple[int, ...], dtype) -> np.ndarray:
    """A column of (nested) fixed-size lists, e.g. joints (21, 3) or masks (21,), as one (n, *shape) array.

    Null list entries are not supported: every row must hold prod(shape) values.
    """
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    vals = col
    while _is_list(vals.type):
        vals = vals.flatten()
    return np.asarray(vals.to_numpy(zero_copy_only=False), dtype).reshape((len(col), *shape))


def row_ranges(ids: pa.ChunkedArray | pa.Array) -> dict[str, tuple[int, int]]:
    """value -> (first row, one past its last row) for rows grouped by value, e.g. a table's rows
    by recording_id as the writers keep them. A value whose rows form more than one run (not
    contiguous) is left out; nulls are skipped."""
    if isinstance(ids, pa.ChunkedArray):
        ids = ids.combine_chunks()
    if len(ids) == 0:
        return {}
    encoded = pc.dictionary_encode(ids)
    codes = encoded.indices.fill_null(-1).to_numpy(zero_copy_only=False)
    names = encoded.dictionary.to_pylist()
    starts = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
    stops = np.r_[starts[1:], len(codes)]
    run_codes = codes[starts]
    runs_per_value = np.bincount(run_codes[run_codes >= 0], minlength=len(names))
    return {
        names[c]: (int(a), int(b))
        for c, a, b in zip(run_codes.tolist(), starts.tolist(), stops.tolist(), strict=True)
        if c >= 0 and runs_per_value[c] == 1
    }

"""Reading NumPy ``.npy`` and ``.npz`` files that may be damaged or hostile.

``np.load`` trusts an array's header: a header that claims a shape of
``(10**10, 2)`` makes it allocate 149 GiB before it reads a byte (a
``MemoryError``, or a machine that swaps), and a small ``.npz`` may unpack
to gigabytes.  Here every header is read first and its claim checked
against the bytes that are really there (the file's size, or the archive
member's recorded uncompressed size, which :mod:`zipfile` enforces while
it reads), object arrays are refused before any unpickling, and every
failure of the underlying parsers is reported as a
:class:`~periodic_ds.errors.DemonstrationError` naming the file.
"""

from __future__ import annotations

import struct
import tokenize
import zipfile
import zlib
from pathlib import Path

import numpy as np
from numpy.lib import format as npformat

from ..errors import DemonstrationError

__all__ = ["read_npy", "read_npz", "MAX_NPZ_BYTES"]

#: Most bytes the arrays of one ``.npz`` may unpack to (a demonstration of 10⁶ samples of 10 columns is 80 MB).
MAX_NPZ_BYTES = 1 << 30

# What NumPy's and zipfile's parsers raise on damaged input (each a refusal of that file, nothing else).
_PARSE_ERRORS = (ValueError, OSError, EOFError, KeyError, IndexError, TypeError, SyntaxError, struct.error,
                 zlib.error, zipfile.BadZipFile, NotImplementedError, OverflowError, RecursionError,
                 tokenize.TokenError)


def _read_header(fh, what: str) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from an open ``.npy`` stream positioned at its start (refuses object dtypes)."""
    try:
        version = npformat.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = npformat.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = npformat.read_array_header_2_0(fh)
        else:
            raise ValueError(f"npy format version {version[0]}.{version[1]} (this reader knows 1.0 and 2.0)")
    except _PARSE_ERRORS as exc:
        raise DemonstrationError(f"{what}: not a valid .npy array ({type(exc).__name__}: {exc})") from exc
    if dtype.hasobject:
        raise DemonstrationError(f"{what}: the array holds Python objects (dtype {dtype}), which only a pickle "
                                 "can store, and a pickle can run code: refused; save a numeric array instead "
                                 "(np.save(path, np.asarray(x, float)))")
    if dtype.kind not in "iuf":
        raise DemonstrationError(f"{what}: array must be real numeric, got dtype {dtype}")
    if any(n < 0 for n in shape):
        raise DemonstrationError(f"{what}: the header records a negative shape {shape}")
    return shape, dtype


def _read_data(fh, shape, dtype, available: int, what: str) -> np.ndarray:
    """The array of ``shape``, ``dtype`` from ``fh`` once its header claim fits in ``available`` bytes."""
    need = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if need > available:
        raise DemonstrationError(
            f"{what}: the header records shape {shape} of {dtype} ({need} bytes) but only {available} bytes "
            "follow it: the file is truncated or damaged")
    try:
        data = fh.read(need)
        if len(data) != need:
            raise EOFError(f"read {len(data)} of {need} bytes")
        return np.frombuffer(data, dtype=dtype).reshape(shape).astype(np.float64)
    except _PARSE_ERRORS as exc:
        raise DemonstrationError(f"{what}: cannot read the array ({type(exc).__name__}: {exc})") from exc


def read_npy(path: Path) -> np.ndarray:
    """The numeric array of a ``.npy`` file as float64, its header checked against the file's size."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            shape, dtype = _read_header(fh, str(path))
            return _read_data(fh, shape, dtype, size - fh.tell(), str(path))
    except OSError as exc:
        raise DemonstrationError(f"{path}: cannot read the file ({exc})") from exc


def read_npz(path: Path, max_bytes: int | None = None) -> dict[str, np.ndarray]:
    """The arrays of a ``.npz`` archive (name without ``.npy`` -> float64 array), in the archive's order.

    Each member's header is checked against its recorded uncompressed size,
    and the sizes together must stay within ``max_bytes`` (default :data:`MAX_NPZ_BYTES`).
    """
    max_bytes = MAX_NPZ_BYTES if max_bytes is None else max_bytes
    try:
        with zipfile.ZipFile(path) as zf:
            infos = [i for i in zf.infolist() if not i.is_dir()]
            if not infos:
                raise DemonstrationError(f"{path}: the .npz archive holds no arrays")
            foreign = [i.filename for i in infos if not i.filename.endswith(".npy")]
            if foreign:
                raise DemonstrationError(f"{path}: not a NumPy .npz archive (it holds {foreign[:3]}, not .npy "
                                         "arrays); write one with np.savez(path, t=t, x=x, y=y)")
            total = sum(i.file_size for i in infos)
            if total > max_bytes:
                raise DemonstrationError(f"{path}: the archive unpacks to {total} bytes (at most {max_bytes}); "
                                         "split the recording")
            arrays = {}
            for info in infos:
                what = f"{path} (array {info.filename[:-4]!r})"
                with zf.open(info) as fh:
                    shape, dtype = _read_header(fh, what)
                    arrays[info.filename[:-4]] = _read_data(fh, shape, dtype, info.file_size - fh.tell(), what)
            return arrays
    except DemonstrationError:
        raise
    except _PARSE_ERRORS as exc:
        raise DemonstrationError(f"{path}: not a readable .npz archive ({type(exc).__name__}: {exc})") from exc

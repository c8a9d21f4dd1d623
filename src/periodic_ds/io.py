"""Saving and loading fitted models: data only, never code.

A model file is a `safetensors <https://github.com/huggingface/safetensors>`_
file: named float arrays (the energy's weights, the GP's training inputs and
weights, the normalisation) plus a JSON header in its metadata with the file
format, the library version, every hyperparameter and a SHA-256 digest of the
arrays and of the rest of the header (format version 2; version-1 files, whose
digest covers the arrays only, still load).  Loading never unpickles anything; a truncated, edited or foreign file
raises :class:`ModelFileError` naming the problem, and so does a file written
by a newer library (a newer format version or a newer ``library_version``:
the message names both versions).  Files are written to a temporary file in
the target folder and moved into place atomically, so a crash or a full disk
never leaves a half-written model: a write that fails raises ``OSError``
naming the path, removes the temporary file and leaves the previous file as
it was.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from ._version import __version__
from .errors import ModelFileError

__all__ = ["ModelFileError", "atomic_write", "save_arrays", "load_arrays", "write_json", "FORMAT", "FORMAT_VERSION"]

FORMAT = "periodic-ds-model"
FORMAT_VERSION = 2  # 2: the digest covers the header too


def atomic_write(path, write) -> Path:
    """Call ``write(tmp_path)`` then move the temporary file onto ``path``.

    The temporary file lives in the same folder (so the final ``os.replace`` is
    atomic) and is removed if ``write`` fails.  The result gets the permissions
    a plain ``open(path, "w")`` would give (``0o666`` less the umask), not the
    owner-only ``0o600`` of :func:`tempfile.mkstemp`.

    Raises
    ------
    OSError
        The folder or the temporary file could not be created, or writing,
        flushing (``fsync``: a full disk may first show there) or the final
        move failed.  Its message names ``path`` and says that the file there,
        if any, is unchanged; ``errno`` is the underlying one (``ENOSPC`` for
        a full disk).  Any other exception of ``write`` (and ``KeyboardInterrupt``)
        propagates as it is, after the temporary file is removed.
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            code = exc.errno if exc.errno is not None else errno.EIO
            raise OSError(code, f"could not write {path} ({exc.strerror or exc}); "
                                + ("the file already there is unchanged" if path.exists() else "nothing was written")
                                + (": free some disk space or write elsewhere" if code in _FULL else "")) from exc
        raise
    return path


_FULL = (errno.ENOSPC, errno.EDQUOT)  # a full disk or quota: say what frees it


def _umask() -> int:
    mask = os.umask(0)  # reading the umask means setting it; put it back at once
    os.umask(mask)
    return mask


def _digest(arrays: dict, header: dict | None = None) -> str:
    """SHA-256 of the arrays and, when given, of the header without its ``sha256`` entry."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    if header is not None:
        h.update(json.dumps({k: v for k, v in header.items() if k != "sha256"}, sort_keys=True).encode())
    return h.hexdigest()


def save_arrays(path, arrays: dict, header: dict) -> Path:
    """Write named arrays and a JSON-serialisable header atomically."""
    from safetensors import SafetensorError
    from safetensors.numpy import save_file

    arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    meta = json.loads(json.dumps(dict(header, format=FORMAT, format_version=FORMAT_VERSION)))  # as it reads back
    meta["sha256"] = _digest(arrays, meta)
    text = json.dumps(meta, sort_keys=True)

    def write(tmp):
        try:
            save_file(arrays, tmp, metadata={"header": text})
        except SafetensorError as exc:  # how safetensors reports a failed write ("I/O error: ... (os error 28)")
            if "I/O error" not in str(exc):
                raise
            found = re.search(r"os error (\d+)", str(exc))
            code = int(found.group(1)) if found else errno.EIO
            raise OSError(code, os.strerror(code)) from exc

    return atomic_write(path, write)


_NOT_A_MODEL = "periodic-ds models are .safetensors files written by model.save()"


def _zip_kind(path: Path) -> str:
    """What a zip archive holds: a torch checkpoint, a NumPy .npz archive or something else (names only)."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError):
        return "a damaged zip archive"
    if any(n == "data.pkl" or n.endswith("/data.pkl") for n in names):
        return "a torch checkpoint written by torch.save"
    if names and all(n.endswith(".npy") for n in names):
        return "a NumPy .npz archive"
    return "a zip archive"


def _sniff_file(path: Path, size: int, head: bytes) -> str | None:
    """What a file looks like when it is not a safetensors file, or None when it could be one.

    Only the leading bytes are read (and, for a zip archive, its list of
    names): nothing is unpickled or executed.
    """
    if size == 0:
        return "an empty file"
    if head[:1] == b"\x80" and len(head) > 1 and 2 <= head[1] <= 5:
        return "a Python pickle, e.g. a .pkl or joblib file"
    if head[:4] == b"PK\x03\x04":
        return _zip_kind(path)
    if head[:6] == b"\x93NUMPY":
        return "a NumPy .npy array"
    if head[:8] == b"\x89HDF\r\n\x1a\n":
        return "an HDF5 file, e.g. a Keras .h5 model"
    if head[:2] == b"\x1f\x8b":
        return "a gzip-compressed file"
    if len(head) >= 9:
        n = int.from_bytes(head[:8], "little")
        if head[8:9] == b"{" and 0 < n <= 100_000_000:  # safetensors caps its header at 100 MB
            return None  # a safetensors header: let the reader judge it (a truncated one is reported as such)
    text = head.lstrip()
    if text[:1] in (b"{", b"["):
        try:
            json.loads(path.read_text(encoding="utf-8"))
            return "a JSON file"
        except (UnicodeDecodeError, ValueError):
            pass
    try:
        head.decode("utf-8")
        return "a text file"
    except UnicodeDecodeError:
        return "unrecognised binary data"


def load_arrays(path) -> tuple[dict, dict]:
    """Read a file written by :func:`save_arrays`, checking it thoroughly.

    A file that is not a safetensors file (a pickle, a torch checkpoint, a
    NumPy array, JSON, text, an empty file, ...) is recognised from its
    leading bytes, never unpickled, and refused with a sentence naming what
    it looks like.

    Returns
    -------
    arrays : dict of str to ndarray
    header : dict

    Raises
    ------
    ModelFileError
        Missing or unreadable file, not a periodic-ds model, a newer format
        version, or arrays that do not match the recorded digest.
    """
    from safetensors import SafetensorError, safe_open
    from safetensors.numpy import load_file

    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file not found: {path}" if not path.exists() else
                             f"{path} is a folder, not a model file")
    with open(path, "rb") as fh:
        head = fh.read(4096)
    kind = _sniff_file(path, path.stat().st_size, head)
    if kind is not None:
        raise ModelFileError(f"{path} is not a periodic-ds model file (it looks like {kind}); {_NOT_A_MODEL}")
    try:
        with safe_open(str(path), framework="np") as fh:
            meta = fh.metadata() or {}
        arrays = load_file(str(path))
    except (SafetensorError, OSError, ValueError, EOFError) as exc:
        raise ModelFileError(f"{path} is not a readable periodic-ds model file (truncated or corrupt?): {exc}") from exc
    try:
        header = json.loads(meta["header"])
    except (KeyError, TypeError, ValueError) as exc:  # JSONDecodeError and RecursionError-free bad text
        raise ModelFileError(f"{path} is not a periodic-ds model file (it is a safetensors file without the "
                             f"periodic-ds header, e.g. weights saved by another program); {_NOT_A_MODEL}") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        found = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise ModelFileError(f"{path} is not a periodic-ds model (format {found!r}); {_NOT_A_MODEL}")
    version = _check_version(path, header)
    expected = _digest(arrays, header) if version >= 2 else _digest(arrays)
    if header.get("sha256") != expected:
        raise ModelFileError(f"{path}: the file does not match its recorded checksum (file edited or damaged)")
    return arrays, header


def _release(version) -> tuple[int, ...] | None:
    """The leading release numbers of a version string (``"0.10.2rc1"`` -> ``(0, 10, 2)``), or None."""
    found = re.match(r"\s*v?(\d+(?:\.\d+)*)", version) if isinstance(version, str) else None
    return tuple(int(n) for n in found.group(1).split(".")[:4]) if found else None


def _check_version(path: Path, header: dict) -> int:
    """The file's format version; ``ModelFileError`` naming both versions for a file of a newer library.

    A file is refused when its format version is newer than :data:`FORMAT_VERSION`,
    or when its ``library_version`` is newer than this library's: a newer
    release may record constants that this one would silently ignore, and a
    controller that quietly differs from the one fitted is worse than an error.
    """
    version = header.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ModelFileError(f"{path}: unknown model format version {version!r} (this library reads versions 1 "
                             f"to {FORMAT_VERSION}); the file is not one that model.save() wrote")
    written = header.get("library_version")
    theirs, ours = _release(written), _release(__version__)
    if version > FORMAT_VERSION or (theirs is not None and ours is not None and _pad(theirs) > _pad(ours)):
        raise ModelFileError(
            f"{path} was written by periodic-ds {written} (model format version {version}), newer than this "
            f"library: periodic-ds {__version__} reads model format versions up to {FORMAT_VERSION} written by "
            f"periodic-ds {__version__} or older. Upgrade periodic-ds (pip install -U periodic-ds) to read it, "
            "or save the model again with this version")
    return version


def _pad(release: tuple[int, ...]) -> tuple[int, ...]:
    return release + (0,) * (4 - len(release))


def write_json(path, obj, *, allow_nan=True):
    """Write ``obj`` as indented JSON, atomically (NumPy arrays and scalars as lists and numbers).

    ``allow_nan=False`` refuses NaN and infinities (``ValueError``) instead of writing the non-standard
    ``NaN`` / ``Infinity`` tokens."""
    text = json.dumps(obj, indent=2, default=_jsonable, allow_nan=allow_nan)
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text + "\n"))


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

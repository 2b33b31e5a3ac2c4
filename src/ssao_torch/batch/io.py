"""Depth-map files in, ambient-visibility images out.

Reading (:func:`read_depth`) turns one file into a 2-D ``(H, W)`` numpy depth map or raises
:class:`DepthFileError` with the file's name and the reason; writing
(:func:`write_visibility`) is atomic: the image goes to a hidden temporary file in the
output's own folder, is flushed to disk, and is renamed over the final name with
``os.replace``, so a reader (or a resumed run) only ever sees complete outputs. A
temporary file is named ``.ssao-tmp.<host>.<pid>.<random>.partial``: no output (whose
name ends in its format's suffix) can match it, and :func:`stale_temp_files` finds only
those whose writer, a process of this host, is no longer alive.

Only regular files are read (a FIFO or a device is refused by name before it is opened,
so it cannot block a run).

Input formats, chosen by suffix:

* ``.npy``: one array; ``.npz``: the array named by ``npz_key`` (default: the only array,
  else the one called ``depth``);
* ``.png``: 16-bit single-channel, ``depth = value * depth_scale`` (0 = background);
* ``.tif`` / ``.tiff``: float (or integer, with ``depth_scale``) single-channel, via tifffile;
* ``.exr``: a float channel (``Z``, ``depth``, ``Y``, or the only one), via the ``openexr``
  package (the OpenEXR project's Python bindings).

An array may be ``(H, W)``, ``(1, H, W)``, ``(H, W, 1)`` or ``(1, 1, H, W)``. Integer maps
need ``depth_scale``; when given, it scales every map, float ones too.

Output formats: ``png`` (8-bit visibility, ``round(255 v)``), ``png16`` (16-bit,
``round(65535 v)``), ``tiff`` (float32) and ``npy`` (float32); one file per input, the
input's stem plus the format's suffix. :func:`write_depth` (npy, tiff, exr) and
:func:`write_sidecar` write what ``ssao-torch render`` makes and :func:`read_depth` and
:func:`read_sidecar` read back.
"""

from __future__ import annotations

import contextlib
import functools
import json
import io
import os
import re
import socket
import stat
import tempfile
import zipfile
from pathlib import Path
from typing import BinaryIO, Callable

import numpy as np
from .._extras import require

__all__ = [
    "atomic_write",
    "INPUT_SUFFIXES",
    "OUTPUT_FORMATS",
    "DEPTH_FORMATS",
    "TEMP_SUFFIX",
    "TEMP_PREFIX",
    "temp_prefix",
    "check_regular_file",
    "DepthFileError",
    "read_depth",
    "sidecar_path",
    "read_sidecar",
    "output_path",
    "write_visibility",
    "encode_visibility",
    "write_depth",
    "write_sidecar",
    "read_visibility",
    "stale_temp_files",
]

#: suffixes (lower case) read as depth maps
INPUT_SUFFIXES: tuple[str, ...] = (".npy", ".npz", ".png", ".tif", ".tiff", ".exr")

#: output format -> file suffix
OUTPUT_FORMATS: dict[str, str] = {"png": ".png", "png16": ".png", "tiff": ".tiff", "npy": ".npy"}

#: depth-map format (of ``ssao-torch render``) -> file suffix
DEPTH_FORMATS: dict[str, str] = {"npy": ".npy", "tiff": ".tiff", "exr": ".exr"}

#: suffix of the hidden temporary file an output is written to before its rename
TEMP_SUFFIX = ".partial"

#: prefix of those temporary files, followed by ``<host>.<pid>.``
TEMP_PREFIX = ".ssao-tmp."

_TEMP_NAME = re.compile(r"^\.ssao-tmp\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>[0-9]+)\.[A-Za-z0-9_]+\.partial$")

_EXR_CHANNELS = ("Z", "depth", "Y")  # tried in this order when no channel is named
_PNG16_MODES = ("I;16", "I;16B", "I;16L", "I")


class DepthFileError(ValueError):
    """A depth-map or sidecar file that cannot be used; ``str()`` is ``"PATH: reason"``."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason


# --------------------------------------------------------------------------- reading


def read_depth(path: str | os.PathLike, *, npz_key: str | None = None, depth_scale: float | None = None,
               exr_channel: str | None = None) -> np.ndarray:
    """One depth-map file as a 2-D array.

    Args:
        path: a file with one of :data:`INPUT_SUFFIXES`.
        npz_key: the array of a ``.npz`` to read (default: the only one, else ``depth``).
        depth_scale: scene units per stored unit (> 0); required for integer maps (16-bit
            PNG), multiplies float maps when given.
        exr_channel: the channel of an ``.exr`` (default: ``Z``, ``depth``, ``Y`` or the only one).

    Returns:
        ``(H, W)`` float32 (float64 for float64 files), the stored values times
        ``depth_scale``; background pixels keep their value (0, negative, NaN, inf).

    Raises:
        DepthFileError: unreadable, corrupt or truncated file, unsupported suffix or pixel
            type, wrong rank, empty array, missing ``depth_scale``, missing reader package.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "d.npy"
        >>> np.save(p, np.full((1, 2, 3), 2.0, np.float32))
        >>> read_depth(p).shape
        (2, 3)
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _READERS:
        raise DepthFileError(path, f"unsupported suffix {path.suffix!r}; expected one of {INPUT_SUFFIXES}")
    check_regular_file(path)
    if depth_scale is not None and not (np.isfinite(depth_scale) and depth_scale > 0):
        raise ValueError(f"depth_scale must be finite and > 0, got {depth_scale}")
    try:
        array = _READERS[suffix](path, npz_key=npz_key, exr_channel=exr_channel)
    except DepthFileError:
        raise
    except (OSError, ValueError, EOFError, KeyError, RuntimeError, zipfile.BadZipFile, SyntaxError) as err:
        # the readers' own words: "image file is truncated", "cannot reshape array", ...
        raise DepthFileError(path, f"cannot read {suffix} file ({type(err).__name__}: {err})") from err
    return _as_depth(array, path, depth_scale)


def check_regular_file(path: str | os.PathLike) -> None:
    """Raise :class:`DepthFileError` unless ``path`` is a regular file (links followed).

    Checked with ``stat`` before any ``open``: opening a FIFO for reading blocks until a
    writer comes, so a FIFO among the inputs would hang a run.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError as err:
        raise DepthFileError(path, f"cannot read ({type(err).__name__}: {err.strerror or err})") from err
    if not stat.S_ISREG(mode):
        kind = ("a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else
                "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else
                "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        raise DepthFileError(path, f"is {kind}, not a regular file; refused")


def _read_npy(path: Path, **_: str | None) -> np.ndarray:
    with open(path, "rb") as f:
        if f.read(6) != b"\x93NUMPY":
            raise DepthFileError(path, "is not a .npy file (no NumPy header)")
    return np.load(path, allow_pickle=False)


def _read_npz(path: Path, *, npz_key: str | None, **_: str | None) -> np.ndarray:
    with np.load(path, allow_pickle=False) as archive:
        names = list(archive.files)
        if npz_key is None:
            if len(names) == 1:
                npz_key = names[0]
            elif "depth" in names:
                npz_key = "depth"
            else:
                raise DepthFileError(path, f"holds arrays {names}; choose one with --npz-key (none is 'depth')")
        if npz_key not in names:
            raise DepthFileError(path, f"has no array {npz_key!r}; it holds {names}")
        return archive[npz_key]


def _read_png(path: Path, **_: str | None) -> np.ndarray:
    Image = require("PIL.Image", "io")

    with Image.open(path) as image:
        if image.format != "PNG":
            raise DepthFileError(path, f"is not a PNG file (Pillow reads it as {image.format})")
        if image.mode not in _PNG16_MODES:
            raise DepthFileError(
                path, f"expected a 16-bit single-channel PNG, got mode {image.mode!r}"
                      + (" (8 bits are too few for depth)" if image.mode == "L" else ""))
        image.load()  # decodes now: truncation raises OSError here
        return np.asarray(image)


def _read_tiff(path: Path, **_: str | None) -> np.ndarray:
    tifffile = require("tifffile", "io")

    with tifffile.TiffFile(path) as tif:
        if len(tif.pages) != 1:
            raise DepthFileError(path, f"holds {len(tif.pages)} TIFF pages (images); expected exactly one "
                                       "depth map: write one page per file")
        return tif.pages[0].asarray()


def _read_exr(path: Path, *, exr_channel: str | None, **_: str | None) -> np.ndarray:
    try:
        OpenEXR = require("OpenEXR", "io")
    except ImportError as err:
        raise DepthFileError(path, "reading EXR needs the Python package 'openexr' "
                                   "(pip install openexr), which is not installed") from err
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        channels = exr.channels()
        names = sorted(channels)
        if exr_channel is None:
            found = [c for c in _EXR_CHANNELS if c in channels] or (names if len(names) == 1 else [])
            if not found:
                raise DepthFileError(path, f"has channels {names}; choose one with --exr-channel "
                                           f"(none of {_EXR_CHANNELS})")
            exr_channel = found[0]
        if exr_channel not in channels:
            raise DepthFileError(path, f"has no channel {exr_channel!r}; it has {names}")
        return np.array(channels[exr_channel].pixels)


_READERS: dict[str, Callable[..., np.ndarray]] = {
    ".npy": _read_npy, ".npz": _read_npz, ".png": _read_png, ".tif": _read_tiff, ".tiff": _read_tiff,
    ".exr": _read_exr,
}


def _as_depth(array: np.ndarray, path: Path, depth_scale: float | None) -> np.ndarray:
    """Rank, pixel type and scale checks -> ``(H, W)`` float32/float64."""
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu":
        kind = array.dtype if isinstance(array, np.ndarray) else type(array).__name__
        raise DepthFileError(path, f"expected a numeric (float or integer) array, got {kind}")
    shape = array.shape
    if array.ndim == 3 and shape[0] == 1:
        array = array[0]
    elif array.ndim == 3 and shape[2] == 1:
        array = array[..., 0]
    elif array.ndim == 4 and shape[:2] == (1, 1):
        array = array[0, 0]
    if array.ndim != 2:
        raise DepthFileError(path, f"expected one 2-D depth map of shape (H, W), (1, H, W), (H, W, 1) or "
                                   f"(1, 1, H, W), got shape {shape}")
    if array.size == 0:
        raise DepthFileError(path, f"is empty (shape {shape})")
    if array.dtype.kind in "iu":
        if depth_scale is None:
            raise DepthFileError(path, f"holds integers ({array.dtype}); give --depth-scale "
                                       "(scene units per stored unit)")
        array = array.astype(np.float32)
    elif array.dtype != np.float64:
        array = array.astype(np.float32)
    if depth_scale is not None:
        with np.errstate(over="ignore", invalid="ignore"):
            array = array * array.dtype.type(depth_scale)
    return np.ascontiguousarray(array)


def sidecar_path(path: str | os.PathLike) -> Path:
    """The intrinsics sidecar of a depth map: ``<folder>/<stem>.json``."""
    path = Path(path)
    return path.with_name(path.stem + ".json")


def read_sidecar(path: str | os.PathLike) -> np.ndarray:
    """Intrinsics from a JSON sidecar.

    The file holds an object with either ``"K"`` (3 x 3 nested lists, pixels, last row
    ``[0, 0, 1]``) or ``"fx"``, ``"fy"``, ``"cx"``, ``"cy"`` (pixels, OpenCV: pixel centres
    at integer coordinates). Other keys are ignored.

    Returns:
        ``(3, 3)`` float64 K.

    Raises:
        DepthFileError: unreadable JSON, missing or non-numeric entries, fx or fy <= 0.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "d.json"
        >>> _ = p.write_text('{"fx": 50, "fy": 50, "cx": 15.5, "cy": 11.5}')
        >>> read_sidecar(p)[0].tolist()
        [50.0, 0.0, 15.5]
    """
    path = Path(path)
    check_regular_file(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise DepthFileError(path, f"cannot read the intrinsics sidecar ({type(err).__name__}: {err})") from err
    if not isinstance(data, dict):
        raise DepthFileError(path, f"expected a JSON object with 'K' or 'fx', 'fy', 'cx', 'cy', got "
                                   f"{type(data).__name__}")
    if "K" in data:
        entries = data["K"]
    else:
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise DepthFileError(path, f"needs 'K' or all of 'fx', 'fy', 'cx', 'cy'; missing {missing}")
        entries = [[data["fx"], 0.0, data["cx"]], [0.0, data["fy"], data["cy"]], [0.0, 0.0, 1.0]]
    bad = [v for v in _leaves(entries) if isinstance(v, bool) or not isinstance(v, (int, float))]
    if bad:
        raise DepthFileError(path, f"intrinsics must be numbers (true/false are not), got {bad[0]!r} in "
                                   f"{entries!r}")
    try:
        K = np.array(entries, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise DepthFileError(path, f"intrinsics must be numbers, got {entries!r}") from err
    if K.shape != (3, 3):
        raise DepthFileError(path, f"'K' must be 3 x 3, got shape {K.shape}")
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and (K[2] == (0.0, 0.0, 1.0)).all()
            and K[1, 0] == 0.0):
        raise DepthFileError(path, f"K must be finite, [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx > 0 and "
                                   f"fy > 0, got {K.tolist()}")
    return K


def _leaves(value: object) -> list[object]:
    """The non-list entries of nested lists (JSON arrays), depth first."""
    if isinstance(value, list):
        return [leaf for item in value for leaf in _leaves(item)]
    return [value]


# --------------------------------------------------------------------------- writing


def output_path(path: str | os.PathLike, out_dir: str | os.PathLike, fmt: str) -> Path:
    """Where the visibility of input ``path`` goes: ``out_dir / (stem + suffix of fmt)``."""
    if fmt not in OUTPUT_FORMATS:
        raise ValueError(f"fmt must be one of {tuple(OUTPUT_FORMATS)}, got {fmt!r}")
    return Path(out_dir) / (Path(path).stem + OUTPUT_FORMATS[fmt])


def write_visibility(visibility: np.ndarray, path: str | os.PathLike, fmt: str) -> None:
    """Write one visibility image atomically (temporary file, fsync, ``os.replace``).

    Args:
        visibility: ``(H, W)`` floats in [0, 1].
        path: the final file name (its folder must exist).
        fmt: one of :data:`OUTPUT_FORMATS`.

    On any exception (KeyboardInterrupt included) the temporary file is removed and the
    final name is untouched: it is either absent, the old file, or the complete new one.
    """
    data = encode_visibility(visibility, fmt)
    atomic_write(Path(path), lambda f: f.write(data))


def encode_visibility(visibility: np.ndarray, fmt: str) -> bytes:
    """The bytes :func:`write_visibility` writes: one visibility image in format ``fmt``.

    Encoding before writing lets a caller know the file's digest before the file exists
    (the batch tool records an output before renaming it into place).

    Args:
        visibility: ``(H, W)`` floats in [0, 1]; fmt: one of :data:`OUTPUT_FORMATS`.
    """
    if fmt not in OUTPUT_FORMATS:
        raise ValueError(f"fmt must be one of {tuple(OUTPUT_FORMATS)}, got {fmt!r}")
    vis = np.asarray(visibility, dtype=np.float32)
    if vis.ndim != 2:
        raise ValueError(f"visibility must have shape (H, W), got {vis.shape}")
    buffer = io.BytesIO()
    _ENCODERS[fmt](vis, buffer)
    return buffer.getvalue()


def _encode_png(vis: np.ndarray, f: BinaryIO, peak: int, dtype: type) -> None:
    Image = require("PIL.Image", "io")

    Image.fromarray(np.rint(np.clip(vis, 0.0, 1.0) * peak).astype(dtype)).save(f, format="PNG")


def _encode_tiff(vis: np.ndarray, f: BinaryIO) -> None:
    tifffile = require("tifffile", "io")

    tifffile.imwrite(f, vis)


_ENCODERS: dict[str, Callable[[np.ndarray, BinaryIO], None]] = {
    "png": lambda vis, f: _encode_png(vis, f, 255, np.uint8),
    "png16": lambda vis, f: _encode_png(vis, f, 65535, np.uint16),
    "tiff": _encode_tiff,
    "npy": lambda vis, f: np.save(f, vis, allow_pickle=False),
}


def atomic_write(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Call ``write(f)`` on a temporary file beside ``path``, fsync it, rename it into place.

    A reader sees the old file or the complete new one, never a partial one; on any
    error (Ctrl-C included) the temporary file is removed and the error re-raised.
    """
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temp_prefix(), suffix=TEMP_SUFFIX)
    try:
        os.close(fd)  # reopened by name: some encoders (tifffile) want a named file object
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 -> what open() would have made
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@functools.lru_cache(maxsize=1)
def _umask() -> int:
    """The process's umask, read once (reading it means setting it, not thread-safe)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_depth(depth: np.ndarray, path: str | os.PathLike, fmt: str = "npy") -> None:
    """Write one linear depth map atomically, readable by :func:`read_depth`.

    Args:
        depth: ``(H, W)`` linear depth, 0 = background.
        path: the final file name; fmt: ``"npy"``, ``"tiff"`` (float32) or ``"exr"``
            (float32 channel ``Z``, needs the ``openexr`` package).
    """
    if fmt not in DEPTH_FORMATS:
        raise ValueError(f"fmt must be one of {tuple(DEPTH_FORMATS)}, got {fmt!r}")
    array = np.asarray(depth, dtype=np.float32)
    if array.ndim != 2:
        raise ValueError(f"depth must have shape (H, W), got {array.shape}")
    encode = _encode_exr if fmt == "exr" else _ENCODERS[fmt]
    atomic_write(Path(path), lambda f: encode(array, f))


def _encode_exr(array: np.ndarray, f: BinaryIO) -> None:
    OpenEXR = require("OpenEXR", "io")

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Z": array}) as exr:
        exr.write(f.name)


def write_sidecar(K: np.ndarray, path: str | os.PathLike, **extra: object) -> None:
    """Write intrinsics (and ``extra`` JSON-able entries) as a sidecar :func:`read_sidecar` reads.

    Args:
        K: ``(3, 3)`` intrinsics in pixels; written as ``fx``, ``fy``, ``cx``, ``cy``.
    """
    K = np.asarray(K, dtype=np.float64)
    entries = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    text = json.dumps({**{k: float(v) for k, v in entries.items()}, **extra}, indent=1)
    atomic_write(Path(path), lambda f: f.write(text.encode() + b"\n"))


def temp_prefix() -> str:
    """``.ssao-tmp.<host>.<pid>.``: how this process's temporary files start."""
    return f"{TEMP_PREFIX}{_host()}.{os.getpid()}."


@functools.lru_cache(maxsize=1)
def _host() -> str:
    """This host's name, reduced to letters, digits and '-' (it is part of a file name)."""
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"


def _alive(pid: int) -> bool:
    """Whether process ``pid`` of this host exists (signal 0 probes without sending)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # exists (another user's) or cannot be asked: keep its files
    return True


def stale_temp_files(folder: str | os.PathLike) -> list[Path]:
    """Temporary files in ``folder`` left by a dead writer of this host (safe to delete).

    Only names of :func:`atomic_write`'s pattern count, and only those whose writer pid,
    on this host, is not running: a live writer's file (another run, a shard) and another
    host's (a shared file system) are never listed.
    """
    folder = Path(folder)
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    stale = []
    for name in names:
        match = _TEMP_NAME.match(name)
        if match and match["host"] == _host() and int(match["pid"]) != os.getpid() and not _alive(int(match["pid"])):
            stale.append(folder / name)
    return sorted(stale)


def read_visibility(path: str | os.PathLike) -> np.ndarray:
    """An output of :func:`write_visibility` back as ``(H, W)`` float32 in [0, 1].

    PNG values are divided by their peak (255 or 65535, from the bit depth).

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "v.png"
        >>> write_visibility(np.array([[0.0, 1.0]]), p, "png16")
        >>> read_visibility(p).tolist()
        [[0.0, 1.0]]
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".png":
        Image = require("PIL.Image", "io")

        with Image.open(path) as image:
            peak = 255.0 if image.mode == "L" else 65535.0
            return (np.asarray(image).astype(np.float32) / peak).astype(np.float32)
    if suffix in (".tif", ".tiff"):
        tifffile = require("tifffile", "io")

        return tifffile.imread(path).astype(np.float32)
    if suffix == ".npy":
        return np.load(path, allow_pickle=False).astype(np.float32)
    raise ValueError(f"path must end in .png, .tif, .tiff or .npy, got {path.name!r}")

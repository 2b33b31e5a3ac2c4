"""Native kernels: C sources shipped with the package, compiled on first use with the
system's C compiler and loaded with :mod:`ctypes`.

A kernel is one C file beside the method it fuses (for example
``methods/gtao_kernel.c``): plain C over float32 planes, no torch headers, so that it
builds in about a second (``torch.utils.cpp_extension`` would compile torch's headers, tens
of seconds, and needs ninja). The shared library is cached under :func:`cache_dir`, named
by a hash of the source and the compiler command, and written to a temporary name and
renamed into place, so that concurrent processes (test workers, batch workers) never load
a half-written file. Where no C compiler is found or the build fails, :func:`load` returns
None (under ``compile=True`` after one warning per kernel, naming the reason): the caller
then runs its tensor code, with the same values up to float rounding.

The kernels run by default where they apply (:func:`set_native`; ``SSAO_TORCH_NATIVE=0``
in the environment turns the default off, ``compile=True`` still asks for them): they are
tested equal to the tensor code within float rounding and run several times faster
(docs/BENCHMARKS.md, row 3).

A kernel is built with OpenMP where the compiler has it (:data:`OPENMP_FLAGS`): its bands
of rows then run on the threads of torch's own OpenMP runtime, as many as
``torch.get_num_threads()``. Without OpenMP they run on Python threads
(:func:`parallel_rows`: :mod:`ctypes` releases the GIL during the call). Either way the
rows are computed independently, so the values do not depend on the threads. :func:`run` is
every kernel's call (load, declare, bands of rows); :func:`accepts` the tensors every kernel needs.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import platform
import re
import shlex
import shutil
import subprocess
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from contextlib import contextmanager
from typing import Callable, Iterator

import torch

from .sampling import get_compile

__all__ = ["OPENMP_FLAGS", "PARALLEL_WORK", "THREAD_WORK", "accepts", "cache_dir", "compiler", "get_native",
           "layout_params", "load", "openmp", "parallel_rows",
           "pointer", "run", "set_native",
           "using", "wanted"]

#: Compiler flags: optimised, position-independent, and no contraction of ``a * b + c``
#: into fused multiply-adds (the tensor code rounds each product, so must the kernel). The
#: kernels compute on finite numbers for any sane camera, so the compiler may assume no NaN,
#: infinity, signed zero or floating-point trap: that turns their selects and minima into
#: vector instructions and changes no finite value (a degenerate camera may give NaN values;
#: the kernels clamp every index as an integer, so it never reads outside the view).
FLAGS = ("-O3", "-fPIC", "-shared", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math",
         "-ffinite-math-only", "-fno-signed-zeros")


#: the instruction sets torch's "AVX512" capability implies (AVX-512 F, BW, DQ, VL, and FMA
#: and the bit-manipulation sets of every such CPU): masked vector selects, 64-bit lanes
#: for the bitmask words, wider gathers. FMA is only enabled, never used for ``a * b + c``
#: (``-ffp-contract=off``), so the values are those of the AVX2 build.
AVX512_FLAGS = ("-mavx2", "-mfma", "-mbmi", "-mbmi2", "-mlzcnt", "-mavx512f", "-mavx512bw", "-mavx512dq",
                "-mavx512vl")


def vector_flags() -> tuple[str, ...]:
    """Flags for the widest vector instructions torch itself uses on this CPU
    (``torch.backends.cpu.get_cpu_capability()``): :data:`AVX512_FLAGS` on an x86-64 CPU
    with AVX-512 (faster than the AVX2 build, most for the slice kernels' 64-bit words and
    selects; docs/BENCHMARKS.md times the default), ``-mavx2`` on one with AVX2 (gathers for
    the kernels' depth reads), none elsewhere (the baseline target's vectors, SSE2 or NEON).
    Kept in the cache key, so a library is never loaded on a CPU it was not built for."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return ()
    capability = torch.backends.cpu.get_cpu_capability()
    return AVX512_FLAGS if capability == "AVX512" else ("-mavx2",) if capability == "AVX2" else ()

#: seconds a kernel's build may take before it counts as failed
BUILD_TIMEOUT_S = 120

_loaded: dict[str, ctypes.CDLL | None] = {}
_errors: dict[str, str] = {}  # kernel source -> why it could not be built or loaded
_openmp: dict[str, bool] = {}  # kernel source -> built with OpenMP
_warned: set[str] = set()
_enabled = [os.environ.get("SSAO_TORCH_NATIVE", "1") != "0"]


def set_native(enabled: bool) -> None:
    """Let the methods that have a native kernel run it without ``compile=True`` (the
    default: on, unless the environment sets ``SSAO_TORCH_NATIVE=0``). Off, they run it only
    under ``compile=True``. Where a kernel cannot be built, the call runs the tensor code,
    silently on the default path and after one warning under ``compile=True``."""
    if not isinstance(enabled, bool):
        raise TypeError(f"enabled must be a bool, got {type(enabled).__name__}")
    _enabled[0] = enabled


def get_native() -> bool:
    """Whether native kernels run without ``compile=True`` (:func:`set_native`)."""
    return _enabled[0]


@contextmanager
def using(enabled: bool) -> Iterator[None]:
    """Context manager: :func:`set_native` inside the block, the previous state after (also
    when the block raises). ``with using(False):`` runs the tensor code (without ``compile=True``).

    Example:
        >>> with using(False):
        ...     get_native()
        False
    """
    previous = get_native()
    set_native(enabled)
    try:
        yield
    finally:
        _enabled[0] = previous


def wanted() -> bool:
    """Whether a method with a native kernel should try it now: ``compile=True``
    (:func:`ssao_torch.sampling.get_compile`) or :func:`get_native`."""
    return get_compile() or get_native()


def cache_dir() -> Path:
    """Where built kernels are kept: ``$SSAO_TORCH_CACHE/native``, else
    ``$XDG_CACHE_HOME/ssao_torch/native``, else ``~/.cache/ssao_torch/native``."""
    root = os.environ.get("SSAO_TORCH_CACHE")
    if root:
        return Path(root) / "native"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ssao_torch" / "native"


def compiler() -> list[str] | None:
    """The C compiler's command: ``$CC`` if set (split as a shell would, so ``"ccache gcc"``
    works), else the first of ``cc``, ``gcc``, ``clang`` on the ``PATH``; None if there is none."""
    named = shlex.split(os.environ.get("CC", ""))
    if named:
        found = shutil.which(named[0])
        return None if found is None else [found, *named[1:]]
    return next(([found] for name in ("cc", "gcc", "clang") if (found := shutil.which(name))), None)


def _headers(source: Path) -> list[Path]:
    """The headers whose text is part of ``source``'s cache key: those beside it and those it
    includes by a quoted relative path (``#include "methods/slice_kernel.h"``)."""
    named = re.findall(r'^\s*#\s*include\s+"([^"]+)"', source.read_text(), flags=re.MULTILINE)
    found = {path.resolve() for path in source.parent.glob("*.h")}
    found |= {(source.parent / name).resolve() for name in named if (source.parent / name).is_file()}
    return sorted(found)


def _build(source: Path, extra: tuple[str, ...] = ()) -> Path:
    """Compile ``source`` with the flags ``extra`` beside :data:`FLAGS` into the cache (if
    not there yet) and return the library's path.

    Raises:
        RuntimeError: no compiler, or the compiler failed (its message included).
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC, or install cc, gcc or clang)")
    text = b"".join(path.read_bytes() for path in (source, *_headers(source)))
    flags = (*FLAGS, *vector_flags(), *extra)
    # the machine and the compiler binary too: a cache shared by machines of two kinds, or
    # kept across a compiler upgrade, then holds one library per kind
    binary = os.path.realpath(cc[0])
    made = str(os.stat(binary).st_mtime_ns) if os.path.exists(binary) else ""
    identity = "\0".join((platform.machine(), *cc, binary, made, *flags))
    key = hashlib.sha256(text + identity.encode()).hexdigest()[:16]
    folder = cache_dir()
    target = folder / f"{source.stem}-{key}.so"
    failed = target.with_suffix(".failed")  # a build that failed with these flags: not tried again
    if target.exists():
        return target
    if failed.exists():
        raise RuntimeError(failed.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    fd, partial = tempfile.mkstemp(prefix=f".{source.stem}-", suffix=".so", dir=folder)
    os.close(fd)
    try:
        try:
            result = subprocess.run([*cc, *flags, "-o", partial, str(source), "-lm"], capture_output=True, text=True,
                                    timeout=BUILD_TIMEOUT_S)
        except (OSError, subprocess.TimeoutExpired) as error:
            raise RuntimeError(f"{' '.join(cc)} could not build {source.name}: {error}") from None
        if result.returncode != 0:
            message = (result.stderr or result.stdout).strip().splitlines()
            reason = f"{' '.join(cc)} failed: {message[0] if message else 'exit status ' + str(result.returncode)}"
            if extra:  # remembered, so that the build without them does not wait for it each time
                failed.write_text(reason)
            raise RuntimeError(reason)
        if os.path.getsize(partial) == 0:  # a "compiler" that exits 0 and writes nothing
            raise RuntimeError(f"{' '.join(cc)} wrote no library for {source.name}")
        os.chmod(partial, 0o755)  # readable by the other users of a shared cache
        os.replace(partial, target)  # atomic: another process sees the whole file or none
    finally:
        if os.path.exists(partial):
            os.unlink(partial)
    return target


#: the flags of an OpenMP build, tried first: its bands of rows run on the threads of
#: torch's own OpenMP runtime (the ``libgomp.so.1`` torch loaded, which the dynamic loader
#: gives the kernel too), workers that a torch operation has just used; without OpenMP (a
#: compiler without it), the bands run on Python threads (:func:`parallel_rows`)
OPENMP_FLAGS = ("-fopenmp",)


def load(source: Path) -> ctypes.CDLL | None:
    """The kernel library built from the C file ``source`` (with OpenMP where the compiler
    has it: :data:`OPENMP_FLAGS`), or None where it cannot be built or loaded: under
    ``compile=True`` (which asked for it) after one warning naming the reason, on the
    default path (:func:`get_native`) silently, since the tensor code gives the same values.
    :func:`run` declares and calls its functions."""
    name = str(source)
    if name not in _loaded:
        _loaded[name] = None
        for extra in (OPENMP_FLAGS, ()):
            try:
                _loaded[name] = ctypes.CDLL(str(_build(source, extra)))
                _openmp[name] = bool(extra)
                _errors.pop(name, None)  # an OpenMP build's failure, where the plain build succeeded
                break
            except (OSError, RuntimeError) as error:
                _errors[name] = str(error)
    if _loaded[name] is None and get_compile() and name not in _warned:
        _warned.add(name)
        warnings.warn(f"the native kernel {source.name} is not available ({_errors[name]}); the tensor code runs "
                      "instead, with the same values", RuntimeWarning, stacklevel=3)
    return _loaded[name]


def openmp(source: Path) -> bool:
    """Whether the kernel of the C file ``source``, loaded by :func:`load`, was built with
    OpenMP (its bands then run on torch's threads, each knowing its thread's index)."""
    return _openmp.get(str(source), False)


def run(source: Path, name: str, argtypes: list, height: int, views: int,
        args: Callable[[int, int, int], tuple], work: int | None = None, threads: int | None = None) -> bool:
    """Call the C function ``name`` of ``source`` (arguments ``argtypes`` and a last int, the
    threads; an int status returned) over the rows of each view,
    ``name(*args(view, start, stop), threads)``; False where the library cannot be built or
    loaded (:func:`load`: the caller then runs its tensor code).

    Built with OpenMP, one call per view covers all its rows on ``torch.get_num_threads()``
    threads (one below :data:`PARALLEL_WORK` of ``work``, the call's taps times pixels);
    without, :func:`parallel_rows` calls it per band of rows, on one thread each.
    ``threads``: at most this many threads (1: the calling thread alone, for a kernel whose
    bands share an output).

    Raises:
        MemoryError: the function returned a status other than 0 (memory for a row's
            arrays refused).
    """
    library = load(source)
    if library is None:
        return False
    function = getattr(library, name)  # a file may hold several functions: each declared at its call
    function.argtypes, function.restype = [*argtypes, ctypes.c_int], ctypes.c_int

    def rows(view: int, start: int, stop: int, threads: int = 1) -> None:
        if function(*args(view, start, stop), threads) != 0:
            raise MemoryError(f"{source.name} could not allocate its arrays for a row of a view")

    if _openmp[str(source)]:
        count = 1 if work is not None and work < PARALLEL_WORK else max(1, torch.get_num_threads())
        count = count if threads is None else max(1, min(count, threads))
        for view in range(views):
            rows(view, 0, height, count)
    else:
        parallel_rows(height, rows, views=views, threads=threads, work=work)
    return True


def run_pixels(source: Path, name: str, argtypes: list, pixels: int, views: int,
               head: Callable[[int], tuple], tail: tuple[torch.Tensor, ...], work: int) -> bool:
    """:func:`run` for a kernel over ranges of a view's flattened pixels:
    ``name(*head(view), start, stop, *tail's pointers, threads)`` over ``[0, pixels)`` of
    each of ``views`` views (``head``: the view's leading arguments, pointers and sizes;
    ``tail``: the contiguous tensors after the range, usually the outputs)."""
    pointers = [pointer(x) for x in tail]

    def args(view: int, start: int, stop: int) -> tuple:
        return (*head(view), start, stop, *pointers)

    return run(source, name, argtypes, pixels, views, args, work=work)


def accepts(*tensors: torch.Tensor | None, pixels: int) -> bool:
    """Whether a native kernel may read these tensors: float32 on the CPU (None skipped),
    none recorded by autograd, a view under 2^31 ``pixels`` (the kernels index a view with
    32-bit ints)."""
    given = [t for t in tensors if t is not None]
    if any(t.dtype != torch.float32 or t.device.type != "cpu" for t in given):
        return False
    return pixels < 2 ** 31 and not (torch.is_grad_enabled() and any(t.requires_grad for t in given))


def layout_params(sampling, height: int, width: int) -> list[float]:
    """The seven numbers of a slice kernel's ``Layout`` (``methods/slice_kernel.h``), from
    a :class:`~ssao_torch.methods.slices.SliceSampling` with plain-number settings, for an
    image of ``height`` x ``width``: search scale, largest screen radius (pixels), sample
    power, the R1 step, ``pi / slices``, the nearest reach (pixels) and the depth-edge gap
    (radii), as :mod:`~ssao_torch.methods.slices` and :mod:`~ssao_torch.methods.taps` use them."""
    from .methods.taps import _EDGE_GAP, _GOLDEN, _MIN_REACH

    return [sampling.search_scale, sampling.max_radius_fraction * max(height, width), float(sampling.sample_power),
            _GOLDEN, math.pi / sampling.slice_count, _MIN_REACH, _EDGE_GAP]


def pointer(tensor: torch.Tensor) -> ctypes.c_void_p:
    """The data pointer of a contiguous CPU tensor, for a kernel's argument (the caller keeps
    the tensor alive during the call)."""
    if not tensor.is_contiguous() or tensor.device.type != "cpu":
        raise ValueError(f"a native kernel needs contiguous CPU tensors, got device {tensor.device}, "
                         f"strides {tensor.stride()}")
    return ctypes.c_void_p(tensor.data_ptr())


#: work (taps times pixels, all views) below which a kernel runs in the calling thread: an
#: OpenMP kernel's (:func:`run`) whole work is then about what handing bands to threads costs
PARALLEL_WORK = 2 ** 15

#: the same for :func:`parallel_rows`'s Python threads (a build without OpenMP), which cost
#: more to hand work to than OpenMP's
THREAD_WORK = 2 ** 21


def parallel_rows(height: int, run: Callable[[int, int, int], None], views: int = 1,
                  threads: int | None = None, work: int | None = None) -> None:
    """``run(view, start, stop)`` over bands of ``height`` rows that cover each of ``views``
    views, on ``threads`` threads (default ``torch.get_num_threads()``), one pool for all the
    views: about four bands per thread in all, so that a thread finishing early takes
    another. ``work``: the call's taps times pixels (all views); below :data:`THREAD_WORK`
    the bands run in the calling thread (None: on threads whatever the work)."""
    threads = max(1, torch.get_num_threads() if threads is None else threads)
    if work is not None and work < THREAD_WORK:
        threads = 1
    if threads == 1 or height * views < 2:
        for view in range(views):
            run(view, 0, height)
        return
    count = min(height, max(1, -(-4 * threads // views)))  # bands per view
    bounds = [round(i * height / count) for i in range(count + 1)]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        futures = [pool.submit(run, view, a, b) for view in range(views)
                   for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        for future in futures:
            future.result()

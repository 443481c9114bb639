"""Compiled-core layer: the one place that configures numba and knows every compiled kernel; no robot, no bus, no
clock. It owns the on-disk cache directory (chosen before numba is imported: NUMBA_CACHE_DIR when the user or the
unit file sets it, else systemd's $CACHE_DIRECTORY of a unit with `CacheDirectory=hilgate`, writable by the
service user even with a read-only install, else $XDG_CACHE_HOME/hilgate/numba or ~/.cache/hilgate/numba, else
$TMPDIR/hilgate-numba-UID; never the package directory, numba's default, so that a read-only install and a
checkout behave alike; a writable directory is seeded with this installation's files of the read-only candidates
before it, systemd's also with those of the service user's own cache, and kernels are compiled in memory at every
start when none is writable; code for a generic CPU, so
that a cache is valid on every machine or VM that shares it), the `kernel` decorator of every per-cycle kernel of the
machines (nopython, cached on disk, no fast-math, so that results are IEEE-exact up to the order of operations; the
GIL kept: a kernel of a few microseconds gains nothing from releasing it and would hand the cycle's thread to
another one mid-cycle), their registry and signatures, `f64` (an argument as the kernels take it), `compile_all`
(before the loop: at start-up; afterwards a call that matches no signature raises instead of compiling; what it
loaded is frozen out of the cyclic garbage collector, gc.freeze), `is_frozen` (whether compile_all has frozen a
kernel: its callers then hand it their arrays unchecked, numba refusing any other type) and
`compilations` (signatures compiled or loaded so far: a test holds it constant across a run). It must not compile
anything inside a cycle.
"""

from __future__ import annotations

import contextlib
import gc
import hashlib
import os
import pwd
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

_ROOT = Path(os.path.abspath(__file__)).parent.parent  # holds the packages below (unresolved, as numba sees it)
_PACKAGES = ("hilgate", "drives", "plant")


def _writable_dir(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError:
        return False
    return True


def _source_cache_dirs(root: Path = _ROOT) -> frozenset[str]:
    """The names of the cache subdirectories numba uses for this installation's sources: a source file's
    kernels are kept under NUMBA_CACHE_DIR in `<its directory's name>_<sha1 of that directory's absolute
    path>` (numba's user-provided cache locator), one per package directory of hilgate, drives and plant."""
    names: set[str] = set()
    for pkg in _PACKAGES:
        for dirpath, _dirs, _files in os.walk(root / pkg):
            path = os.path.abspath(dirpath)
            names.add(f"{os.path.basename(path)}_{hashlib.sha1(path.encode()).hexdigest()}")
    return frozenset(names)


def _seed(target: Path, seeds: list[Path], wanted: frozenset[str] | None = None) -> None:
    """Copy into the cache directory `target` the cache files of read-only caches it lacks (a read-only
    home's warm cache, e.g. inside a VM sharing the host's file system read-only): numba can load only from a
    writable directory. Only the subdirectories of this installation's sources are copied (`wanted`, default
    `_source_cache_dirs()`): a home cache shared by many checkouts holds theirs too (94 MB in 3040 files against
    3.6 MB in 145 of one checkout, measured), and copying them all at every start inside an emulated VM took
    minutes."""
    names = _source_cache_dirs() if wanted is None else wanted
    for seed in seeds:
        try:
            subdirs = [d for d in seed.iterdir() if d.name in names and d.is_dir()]
        except OSError:
            continue
        for sub in subdirs:
            try:
                for src in sub.rglob("*"):
                    dst = target / src.relative_to(seed)
                    if src.is_dir():
                        dst.mkdir(parents=True, exist_ok=True)
                    elif not dst.exists():
                        dst.parent.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(src, dst)
            except OSError:
                continue


def _env_user_cache(env: dict[str, str] | os._Environ[str]) -> Path | None:
    """$XDG_CACHE_HOME/hilgate/numba, else ~/.cache/hilgate/numba from $HOME; None when neither is set."""
    xdg = env.get("XDG_CACHE_HOME") or (str(Path(env["HOME"]) / ".cache") if env.get("HOME") else "")
    return Path(xdg) / "hilgate" / "numba" if xdg else None


def _user_caches(env: dict[str, str] | os._Environ[str]) -> list[Path]:
    """The cache of the user this process runs as: $XDG_CACHE_HOME or $HOME's, and the one under the home
    directory of the password database, which a system unit without `User=` runs without (systemd sets $HOME
    only for a unit with `User=`): a service started as root finds there what a `hilgate sim` of root compiled."""
    own = _env_user_cache(env)
    out = [own] if own is not None else []
    with contextlib.suppress(KeyError, OSError):  # a uid the password database does not know
        out.append(Path(pwd.getpwuid(os.getuid()).pw_dir) / ".cache" / "hilgate" / "numba")
    return out


def choose_cache_dir(env: dict[str, str] | os._Environ[str] = os.environ) -> Path | None:
    """The kernels' cache directory for this environment (module docstring), created and seeded from the
    read-only candidates before it; None if none is writable."""
    explicit = env.get("NUMBA_CACHE_DIR")
    candidates: list[Path] = []
    if explicit:
        candidates.append(Path(explicit))
    systemd = env.get("CACHE_DIRECTORY")  # systemd: CacheDirectory=hilgate -> /var/cache/hilgate
    service = Path(systemd.split(":")[0]) / "numba" if systemd else None
    if service is not None:
        candidates.append(service)
    own = _env_user_cache(env)
    if own is not None:
        candidates.append(own)
    seeds: list[Path] = []
    for c in candidates:
        if _writable_dir(c):
            if c == service:  # a unit's new cache directory also takes what its user's own cache holds
                seeds += [h for h in _user_caches(env) if h != c and h.is_dir()]
            _seed(c, seeds)
            return c
        if c.is_dir():
            seeds.append(c)
    # the temporary directory last, and only looked for now: tempfile.gettempdir() raises when no temporary
    # directory is writable (a unit with ProtectSystem=strict and no PrivateTmp=), whatever came before
    tmp = env.get("TMPDIR")
    if not tmp:
        try:
            tmp = tempfile.gettempdir()
        except OSError:  # FileNotFoundError: "No usable temporary directory found"
            return None
    c = Path(tmp) / f"hilgate-numba-{os.getuid()}"
    if _writable_dir(c):
        _seed(c, seeds)
        return c
    return None


cache_dir = choose_cache_dir()
if cache_dir is not None:
    os.environ["NUMBA_CACHE_DIR"] = str(cache_dir)
# code for a generic x86-64 (the kernels are scalar arithmetic: no loss) so that one cache serves every machine
# that shares it, a VM emulating another CPU included; the user's NUMBA_CPU_NAME wins
os.environ.setdefault("NUMBA_CPU_NAME", "generic")

import numba  # noqa: E402 - after NUMBA_CACHE_DIR is set: numba reads it when it is imported
import numpy as np  # noqa: E402
from numba.core import sigutils  # noqa: E402

_CACHE = cache_dir is not None


@dataclass
class Kernel:
    """A registered kernel: its dispatcher and the signatures `compile_all` compiles."""

    name: str
    dispatcher: Any
    signatures: tuple[Any, ...]  # numba signature strings, or Signatures made of numba types


REGISTRY: list[Kernel] = []


def kernel(*signatures: Any) -> Callable[[Callable[..., Any]], Any]:
    """Decorator: a nopython kernel, cached on disk, registered with the signatures it is called with (each a
    numba signature string, or a Signature of numba types where a string cannot say it, e.g. a read-only
    array; `compile_all` compiles them, so nothing compiles inside a cycle). Without signatures the kernel is
    a helper that other kernels inline; it is compiled with them."""

    def wrap(fn: Callable[..., Any]) -> Any:
        disp = numba.njit(cache=_CACHE, error_model="numpy")(fn)
        if signatures:
            REGISTRY.append(Kernel(f"{fn.__module__}.{fn.__qualname__}", disp, tuple(signatures)))
        return disp

    return wrap


@dataclass
class CompileReport:
    """What `compile_all` did: kernels and signatures, seconds, and the cache directory used."""

    kernels: int
    signatures: int
    seconds: float
    cache_dir: str | None

    def as_dict(self) -> dict[str, Any]:
        return {"kernels": self.kernels, "signatures": self.signatures, "seconds": self.seconds,
                "cache_dir": self.cache_dir}


def compile_all(modules: Sequence[str] | None = None) -> CompileReport:
    """Compile (or load from the cache) every registered kernel of these modules (default: all) for its
    signatures; idempotent. Called before the loop (the machines' tasks call it when they are built)."""
    t0 = time.perf_counter()
    todo = [k for k in REGISTRY if modules is None or k.name.rpartition(".")[0] in modules]
    n = 0
    before = compilations()
    for k in todo:
        k.dispatcher.disable_compile(False)
        for sig in k.signatures:
            # by its argument types alone: the key under which numba caches a kernel compiled by a call, or as
            # the callee of another kernel; with the return type the key differs, and a cache filled by those
            # would miss (and compile again) at the next start
            args, declared = sigutils.normalize_signature(sig)
            k.dispatcher.compile(tuple(args))  # a no-op for argument types compiled (or loaded) already
            got = k.dispatcher.overloads[tuple(args)].signature.return_type
            if declared is not None and got != declared:
                raise TypeError(f"kernel {k.name}: declared to return {declared} for {sig!r}, compiles to {got}")
            n += 1
        # from now on a call that matches no signature raises TypeError instead of compiling in a cycle
        k.dispatcher.disable_compile(True)
    if compilations() != before:
        # numba's type registries, the dispatchers and their loaded code (some 10^5 objects) live as long as
        # the process: out of the cyclic collector's reach from now on, so that the full collection before a
        # loop and the collections at interpreter exit do not walk them again (about 0.1 s each). gc.freeze
        # moves every object alive now, so a reference cycle already unreachable at this point is not
        # reclaimed; objects without cycles are still freed by their reference counts.
        gc.freeze()
    return CompileReport(len(todo), n, time.perf_counter() - t0, None if cache_dir is None else str(cache_dir))


_F64 = np.dtype(np.float64)


def f64(x: object) -> np.ndarray:
    """x as what the kernels take: a C-contiguous, writeable float64 ndarray (x itself when it is one, else a
    copy: a read-only array would need a signature of its own)."""
    if type(x) is np.ndarray and x.dtype is _F64 and x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, dtype=np.float64, order="C")


def is_frozen(dispatcher: Any) -> bool:
    """True once `compile_all` has compiled this kernel's signatures and frozen them: a call then runs the compiled
    code or raises TypeError (numba matches the arguments' types against the signatures and never compiles
    another), so the arrays may go to the kernel unchecked; False before (a call of other types would compile
    a signature of its own: check and convert first). The one place that reads numba's flag for it."""
    return not dispatcher._can_compile


def compilations() -> int:
    """Signatures compiled or loaded so far over every registered kernel (constant once `compile_all` ran and
    every call matches a registered signature)."""
    return sum(len(k.dispatcher.signatures) for k in REGISTRY)


__all__ = ["REGISTRY", "CompileReport", "Kernel", "cache_dir", "choose_cache_dir", "compilations", "compile_all",
           "f64", "is_frozen", "kernel"]

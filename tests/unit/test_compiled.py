"""The compiled core's configuration: where the kernels' cache goes (an explicit NUMBA_CACHE_DIR, systemd's
CacheDirectory, the user's XDG cache, the temporary directory, never a read-only place but seeded from one, in
memory when nothing is writable), what `f64`
passes through untouched, and that a registered kernel called with an unregistered type raises instead of
compiling once compile_all has run, and that compile_all freezes (gc.freeze) once it loaded something new."""

from __future__ import annotations

import gc
import os
from pathlib import Path

import numpy as np
import pytest

from hilgate import compiled
from hilgate.fieldbus import kernels as fieldbus_kernels


def test_an_explicit_numba_cache_dir_wins(tmp_path: Path) -> None:
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "n"), "CACHE_DIRECTORY": str(tmp_path / "s"), "HOME": str(tmp_path)}
    assert compiled.choose_cache_dir(env) == tmp_path / "n"


def test_systemd_cache_directory_then_the_users_cache(tmp_path: Path) -> None:
    assert compiled.choose_cache_dir({"CACHE_DIRECTORY": str(tmp_path / "var")}) == tmp_path / "var" / "numba"
    assert compiled.choose_cache_dir({"XDG_CACHE_HOME": str(tmp_path / "x")}) == tmp_path / "x" / "hilgate" / "numba"
    assert compiled.choose_cache_dir({"HOME": str(tmp_path)}) == tmp_path / ".cache" / "hilgate" / "numba"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_read_only_place_is_passed_over(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        env = {"NUMBA_CACHE_DIR": str(ro / "numba"), "HOME": str(tmp_path / "home")}
        assert compiled.choose_cache_dir(env) == tmp_path / "home" / ".cache" / "hilgate" / "numba"
        assert compiled.choose_cache_dir({"NUMBA_CACHE_DIR": str(ro / "numba"), "TMPDIR": str(ro)}) is None
    finally:
        ro.chmod(0o700)


def test_a_place_nobody_may_write_is_passed_over(tmp_path: Path) -> None:
    # /proc takes no new directories, not even from root (a read-only install's package directory alike)
    env = {"NUMBA_CACHE_DIR": "/proc/hilgate-cache", "CACHE_DIRECTORY": "/proc/hilgate-cache2", "HOME": str(tmp_path)}
    assert compiled.choose_cache_dir(env) == tmp_path / ".cache" / "hilgate" / "numba"
    assert compiled.choose_cache_dir({"NUMBA_CACHE_DIR": "/proc/hilgate-cache", "TMPDIR": "/proc"}) is None
    assert compiled.choose_cache_dir({"TMPDIR": str(tmp_path)}) == tmp_path / f"hilgate-numba-{os.getuid()}"


def test_a_file_where_the_cache_should_be_is_passed_over(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("not a directory")
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "file"), "XDG_CACHE_HOME": str(tmp_path / "x")}
    assert compiled.choose_cache_dir(env) == tmp_path / "x" / "hilgate" / "numba"
    assert compiled.choose_cache_dir({"NUMBA_CACHE_DIR": str(tmp_path / "file"), "TMPDIR": str(tmp_path / "file")}) \
        is None


def test_a_writable_cache_is_seeded_from_the_read_only_ones_before_it(tmp_path: Path) -> None:
    seed = tmp_path / "home-cache"
    (seed / "hilgate" / "machines").mkdir(parents=True)
    (seed / "hilgate" / "machines" / "kernels.f-1.py311.nbi").write_bytes(b"index")
    (seed / "hilgate" / "machines" / "kernels.f-1.py311.1.nbc").write_bytes(b"code")
    target = tmp_path / "tmp-cache"
    (target / "hilgate" / "machines").mkdir(parents=True)
    (target / "hilgate" / "machines" / "kernels.f-1.py311.nbi").write_bytes(b"newer index")
    compiled._seed(target, [seed], frozenset({"hilgate"}))
    assert (target / "hilgate" / "machines" / "kernels.f-1.py311.1.nbc").read_bytes() == b"code"
    assert (target / "hilgate" / "machines" / "kernels.f-1.py311.nbi").read_bytes() == b"newer index"  # kept


def test_f64_passes_what_the_kernels_take_and_copies_the_rest() -> None:
    a = np.zeros(3)
    assert compiled.f64(a) is a
    ro = np.zeros(3)
    ro.flags.writeable = False
    for x in (ro, np.zeros(6)[::2], [1, 2, 3], np.arange(3)):
        y = compiled.f64(x)
        assert y is not x and y.dtype == np.float64 and y.flags.c_contiguous and y.flags.writeable


def test_after_compile_all_an_unregistered_type_raises_instead_of_compiling() -> None:
    compiled.compile_all(("hilgate.fieldbus.kernels",))
    k = np.ones(3)
    with pytest.raises(TypeError):
        fieldbus_kernels.torque_permille(np.ones(3, dtype=np.float32), k, k, np.zeros(3, dtype=np.int64),
                                         np.zeros(3, dtype=bool), np.zeros(3, dtype=bool))
    registered = sum(len(k.signatures) for k in compiled.REGISTRY if k.name.startswith("hilgate.fieldbus.kernels."))
    before = compiled.compilations()
    assert compiled.compile_all(("hilgate.fieldbus.kernels",)).signatures == registered  # idempotent:
    assert compiled.compilations() == before  # nothing compiled again


def test_no_usable_temporary_directory_does_not_hide_systemds_cache_directory(tmp_path: Path,
                                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """ProtectSystem=strict without PrivateTmp=: no temporary directory is writable and tempfile.gettempdir()
    raises; the unit's CacheDirectory is still taken, and with nothing writable the kernels compile in memory."""
    import tempfile

    def no_tmp() -> str:
        raise FileNotFoundError("No usable temporary directory found")

    monkeypatch.setattr(tempfile, "gettempdir", no_tmp)
    assert compiled.choose_cache_dir({"CACHE_DIRECTORY": str(tmp_path / "var")}) == tmp_path / "var" / "numba"
    assert compiled.choose_cache_dir({"CACHE_DIRECTORY": "/proc/hilgate-cache"}) is None


@compiled.kernel("float64(float64)")
def _twice(x: float) -> float:
    return 2.0 * x


def test_compile_all_freezes_what_is_alive_when_it_loaded_something_new() -> None:
    try:
        compiled.compile_all(("hilgate.fieldbus.kernels",))  # loaded here or before
        gc.unfreeze()
        compiled.compile_all(("hilgate.fieldbus.kernels",))  # nothing new: nothing frozen
        assert gc.get_freeze_count() == 0
        assert len(_twice.signatures) == 0  # only compiled here
        compiled.compile_all((__name__,))
        assert len(_twice.signatures) == 1 and _twice(2.0) == 4.0
        assert gc.get_freeze_count() > 0  # the kernels' objects are out of the collector's reach
    finally:
        gc.unfreeze()


def test_a_kernel_declared_with_another_return_type_than_it_compiles_to_is_refused() -> None:
    import numba

    def half(x: float) -> float:
        return 0.5 * x

    bad = compiled.Kernel(f"{__name__}.half", numba.njit(cache=False)(half), ("int64(float64)",))
    compiled.REGISTRY.append(bad)
    try:
        with pytest.raises(TypeError, match=r"half.*declared to return int64.*compiles to float64"):
            compiled.compile_all((__name__,))
    finally:
        compiled.REGISTRY.remove(bad)


def test_the_cache_names_of_the_sources_are_numbas_own() -> None:
    from numba.core.caching import UserProvidedCacheLocator

    from hilgate.fieldbus import kernels as fieldbus_kernels
    from hilgate.machines.hybrid import kernels as hybrid_kernels

    names = compiled._source_cache_dirs()
    for mod in (hybrid_kernels, fieldbus_kernels, compiled):
        assert UserProvidedCacheLocator.get_suitable_cache_subpath(mod.__file__) in names


def test_a_read_only_cache_seeds_only_the_kernels_of_these_sources(tmp_path: Path) -> None:
    seed = tmp_path / "seed"
    ours = sorted(compiled._source_cache_dirs())[0]
    (seed / ours).mkdir(parents=True)
    (seed / ours / "k.nbi").write_bytes(b"index")
    (seed / "kernels_0123456789abcdef").mkdir()  # another checkout's kernels
    (seed / "kernels_0123456789abcdef" / "k.nbi").write_bytes(b"other")
    target = tmp_path / "cache"
    target.mkdir()
    compiled._seed(target, [seed])
    assert (target / ours / "k.nbi").read_bytes() == b"index"
    assert not (target / "kernels_0123456789abcdef").exists()
    (target / ours / "k.nbi").write_bytes(b"newer")  # a file the target has already is kept
    compiled._seed(target, [seed])
    assert (target / ours / "k.nbi").read_bytes() == b"newer"


def test_systemds_cache_directory_is_seeded_from_the_service_users_own_cache(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    ours = sorted(compiled._source_cache_dirs())[0]
    for home in ("home", "passwd-home"):
        (tmp_path / home / ".cache" / "hilgate" / "numba" / ours).mkdir(parents=True)
        (tmp_path / home / ".cache" / "hilgate" / "numba" / ours / f"{home}.nbi").write_bytes(home.encode())

    class Entry:
        pw_dir = str(tmp_path / "passwd-home")

    monkeypatch.setattr(compiled.pwd, "getpwuid", lambda uid: Entry())
    # a unit with User=: $HOME is set (and the password database's home as well)
    got = compiled.choose_cache_dir({"CACHE_DIRECTORY": str(tmp_path / "a"), "HOME": str(tmp_path / "home")})
    assert got == tmp_path / "a" / "numba"
    assert (got / ours / "home.nbi").read_bytes() == b"home"
    # a unit without User= runs without $HOME: the password database's home of its user
    got = compiled.choose_cache_dir({"CACHE_DIRECTORY": str(tmp_path / "b")})
    assert got == tmp_path / "b" / "numba"
    assert (got / ours / "passwd-home.nbi").read_bytes() == b"passwd-home"
    assert not (got / ours / "home.nbi").exists()
    # an explicit NUMBA_CACHE_DIR is the user's choice: nothing is copied into it
    got = compiled.choose_cache_dir({"NUMBA_CACHE_DIR": str(tmp_path / "c"), "HOME": str(tmp_path / "home")})
    assert got == tmp_path / "c" and not (got / ours).exists()

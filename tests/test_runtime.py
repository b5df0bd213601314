"""granchute._runtime: the GRANCHUTE_* variables and the BLAS thread limit."""

import threading
from pathlib import Path

import numpy as np

from granchute import _runtime


def test_environment_accessors_read_the_variables_when_called(monkeypatch, tmp_path):
    monkeypatch.setenv("GRANCHUTE_CACHE_DIR", str(tmp_path))
    assert _runtime.cache_dir() == tmp_path
    monkeypatch.delenv("GRANCHUTE_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _runtime.cache_dir() == tmp_path / "xdg" / "granchute"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert _runtime.cache_dir() == Path.home() / ".cache" / "granchute"
    monkeypatch.delenv("GRANCHUTE_FFT_BACKEND", raising=False)
    assert not _runtime.fft_backend_forced_scipy()
    monkeypatch.setenv("GRANCHUTE_FFT_BACKEND", "SciPy")
    assert _runtime.fft_backend_forced_scipy()
    monkeypatch.delenv("GRANCHUTE_FFT_THREADS", raising=False)
    assert _runtime.fft_threads() == 1
    monkeypatch.setenv("GRANCHUTE_FFT_THREADS", "3")
    assert _runtime.fft_threads() == 3


def test_every_granchute_variable_is_read_in_runtime_only():
    pkg = Path(_runtime.__file__).parent
    readers = sorted(str(p.relative_to(pkg)) for p in pkg.rglob("*.py")
                     if "environ" in p.read_text() and "GRANCHUTE_" in p.read_text())
    assert readers == ["_runtime.py"], readers
    doc = _runtime.__doc__ or ""
    for name in ("GRANCHUTE_CACHE_DIR", "GRANCHUTE_FFT_BACKEND", "GRANCHUTE_FFT_THREADS"):
        assert name in doc


def _blas_threads():
    return [lib["num_threads"] for lib in _runtime.blas_controller().info()]


def test_blas_limit_is_shared_by_concurrent_uses():
    """Concurrent uses share one limit: the first to enter sets it, the last to leave restores it.

    A limit entered in the main thread is seen by worker threads that nest inside it. A limit entered
    first from a worker thread is not checked: OpenBLAS 0.3.30-0.3.31 (numpy's and scipy's wheels)
    read back their old count in that thread, so there the chain may run its products on several
    threads (results differ only by rounding; docs/performance.md, "BLAS threads").
    """
    inside: list[list[int]] = []
    barrier = threading.Barrier(4)

    def work():
        with _runtime.single_thread_blas():
            barrier.wait()
            a = np.ones((64, 64))
            _ = a @ a
            inside.append(_blas_threads())
            barrier.wait()

    with _runtime.single_thread_blas():
        threads = [threading.Thread(target=work) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert _runtime._BLAS["depth"] == 1
    assert len(inside) == 4 and all(n == 1 for row in inside for n in row)
    assert _runtime._BLAS["depth"] == 0 and _runtime._BLAS["limiter"] is None

    workers_alone = [threading.Thread(target=work) for _ in range(4)]
    for t in workers_alone:
        t.start()
    for t in workers_alone:
        t.join()
    assert _runtime._BLAS["depth"] == 0 and _runtime._BLAS["limiter"] is None


def test_blas_limit_is_restored_after_an_exception():
    before = _blas_threads()
    try:
        with _runtime.single_thread_blas():
            raise RuntimeError("boom")
    except RuntimeError:
        pass
    assert _blas_threads() == before

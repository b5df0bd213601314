"""granchute.fft from several threads: one plan shape shared by threads, and the first import racing."""

import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from granchute import fft


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_threads_transforming_one_shape_get_their_own_spectra(dtype):
    n_threads, calls, shape = 6, 150, (2, 4096)
    rng = np.random.default_rng(7)
    inputs = [rng.normal(size=(calls, *shape)).astype(dtype) for _ in range(n_threads)]
    errors: list[str] = []
    start = threading.Barrier(n_threads)

    def work(i: int) -> None:
        start.wait()
        for j in range(calls):
            got = fft.rfft(inputs[i][j])
            want = np.fft.rfft(inputs[i][j].astype(np.float64))
            tol = 1e-9 if dtype == np.float64 else 2e-3
            if got.shape != want.shape or not np.allclose(got, want, rtol=0, atol=tol * np.sqrt(shape[-1])):
                errors.append(f"thread {i}, call {j}: wrong spectrum")
                return

    threads = [threading.Thread(target=work, args=(i,)) for i in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[:3]


def test_a_fresh_process_importing_the_backend_from_two_threads_at_once(tmp_path):
    """The first transform imports pyfftw; two threads doing it together must both succeed."""
    code = """
import threading
import numpy as np
from granchute import fft
barrier = threading.Barrier(2)
out = [None, None]
def work(i):
    barrier.wait()
    x = np.arange(1000.0) * (i + 1)
    out[i] = bool(np.allclose(fft.rfft(x), np.fft.rfft(x))) and fft.backend()
ts = [threading.Thread(target=work, args=(i,)) for i in range(2)]
[t.start() for t in ts]
[t.join() for t in ts]
print(out)
"""
    env = {**os.environ, "GRANCHUTE_CACHE_DIR": str(tmp_path / "cache"), "GRANCHUTE_FFT_BACKEND": ""}
    for _ in range(3):
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
        assert p.returncode == 0, p.stderr
        assert "Traceback" not in p.stderr, p.stderr
        assert p.stdout.strip() == "['pyfftw', 'pyfftw']", p.stdout + p.stderr


def test_fast_length_below_equals_scipy_prev_fast_len():
    """The hand-written 5-smooth length is kept (scipy.fft costs 0.18 s to import); it must agree."""
    import scipy.fft

    assert all(fft.fast_length_below(n) == scipy.fft.prev_fast_len(n, real=True) for n in range(1, 20001))
    for n in (40001, 6_000_000, 2**20 + 1):
        assert fft.fast_length_below(n) == scipy.fft.prev_fast_len(n, real=True)

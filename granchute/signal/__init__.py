"""Signal chain: photodetector counts → surface deformation δh → harmonics of the forcing, spectra.

Forterre & Pouliquen (2003, §3.2–3.3) measure the free-surface deformation from the transmitted
light, δh(t) = −L_a (ln I(t) − ⟨ln I⟩), then take the amplitude a_f and phase φ_f of each harmonic
of the forcing, δh_f = a_f cos(2π f t − φ_f) (their §3.3). This package does that chain, one
module per step (docs/signal.md):

* ``_counts`` — :func:`counts_to_dh` / :func:`recording_to_dh`: dark offset removed, non-positive
  and saturated samples masked and counted, optional block averaging before the log (gain and
  delay corrected at the harmonics, :func:`block_response`), float32 log where precision allows,
  read in bounded-memory chunks.
* ``_harmonics`` — :func:`extract_harmonics`: amplitudes and phases of f0 … K·f0 by least squares
  at the known frequency (``"lsq"``, the default, exact for any number of cycles and samples per
  period) or by the paper's FFT over an integer number of cycles (``"fft"``), with cycle-by-cycle
  complex amplitudes, calibrated 1σ errors from the noise around each harmonic and the
  cycle-to-cycle scatter, and slow drift fitted jointly (``"lsq"``); on a clipped probe, the mask
  widened to the model's clip band before the final fit. ``_fft_method`` holds the FFT extraction,
  ``_clipping`` the flat-top detection, the clip band and the dark-level warning.
* ``_noise`` — :func:`noise_spectra`: the residual spectra next to each harmonic
  (:class:`NoiseSpectra`), for the correlated-noise errors of :mod:`granchute.dispersion`.
* ``_forcing`` — :func:`estimate_forcing_hz`: f0 from the spectrum, refined by the phase
  progression across cycles; :func:`refine_forcing_hz`: the mean frequency near a given f0 from the
  phase progression of the extracted harmonics.
* ``_spectra`` — :func:`power_spectrum`: power spectra averaged over segments of whole cycles
  (paper fig. 6b, d); :func:`averaged_spectrum_for_report` for a recording's figure.
* ``_phase`` — :func:`cross_spectral_phase`: the cross-spectral phase of broadband content between
  two probes, integrated up from f = 0 (used by :mod:`granchute.dispersion` to fix integer cycle
  counts).

Phase convention (docs/signal.md, "Harmonic extraction"): δh_f(t) = a cos(2π f (t − t0_s) − φ),
i.e. φ is the phase at the first sample time ``t0_s`` of the recording; complex amplitudes are
c = a e^{−iφ}, so that δh_f = Re(c e^{2πi f (t − t0_s)}).

Log bias (docs/signal.md, "Log bias"): with relative (multiplicative) intensity noise r, ln I has
noise r and the amplitudes are unbiased; with additive noise of relative size r the amplitude is
biased upward by about r² (+1.2 % at r = 0.1). Averaging B counts before the log divides the
noise variance, and so this bias, by B (r² → r²/B); the block mean's own gain
H_B(f) = sin(π f B/fs)/(B sin(π f/fs)) and delay (B − 1)/(2 fs) are corrected exactly at each
harmonic. The second-order difference between ln(mean I) and mean(ln I) inside a block is
(a_lnI²/4)(π f B/fs)²/3 for a harmonic of log amplitude a_lnI, i.e. below 1e-4 a_lnI² at the
default block length: negligible.

BLAS threads are limited to one around the chain's matrix products by
:func:`granchute._runtime.single_thread_blas`.
"""

from __future__ import annotations

from granchute._runtime import single_thread_blas as _single_thread_blas  # noqa: F401 - kept importable
from granchute.signal._common import as_input as _as_input  # noqa: F401 - kept importable
from granchute.signal._common import fast_len as _fast_len  # noqa: F401
from granchute.signal._common import legendre_fit as _legendre_fit  # noqa: F401
from granchute.signal._counts import DeltaH, block_response, counts_to_dh, recording_to_dh
from granchute.signal._counts import _auto_block as _auto_block  # used by benchmarks/signal_chain.py
from granchute.signal._forcing import ForcingEstimate, estimate_forcing_hz, refine_forcing_hz
from granchute.signal._harmonics import DEFAULT_METHOD, Harmonics, Method, extract_harmonics
from granchute.signal._noise import NoiseSpectra, noise_spectra
from granchute.signal._phase import CrossPhase, cross_spectral_phase
from granchute.signal._phase import _tukey as _tukey
from granchute.signal._spectra import Spectrum, TracesAndSpectra, averaged_spectrum_for_report, power_spectrum

__all__ = [
    "DEFAULT_METHOD",
    "CrossPhase",
    "DeltaH",
    "ForcingEstimate",
    "Harmonics",
    "Method",
    "NoiseSpectra",
    "Spectrum",
    "TracesAndSpectra",
    "averaged_spectrum_for_report",
    "block_response",
    "counts_to_dh",
    "cross_spectral_phase",
    "estimate_forcing_hz",
    "extract_harmonics",
    "noise_spectra",
    "power_spectrum",
    "recording_to_dh",
    "refine_forcing_hz",
]

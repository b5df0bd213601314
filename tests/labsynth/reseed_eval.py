"""granchute's cycle counts and pulls on the corpus reseeded: ``python -m tests.labsynth.reseed_eval [N]``.

Reruns every case of :data:`tests.labsynth.corpus.CASES` with its seed moved by 1000·s for
s = 0 … N − 1 (N = 10 by default), analysed as ``tests/test_corpus.py`` does, and prints per seed set
the entries with a resolved v_φ, any wrong count reported as resolved and any |pull| > 4; then the
totals, the RMS and the largest |pull| of σ and v_φ. With ``--reference``
(``python -m tests.labsynth.reseed_eval 6 --reference``, about 15 s per set) the independent
reference runs on every set too, and the entries it is confident about that granchute leaves
unresolved are listed and counted.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

import tests.test_corpus as corpus_test
from tests.labsynth import corpus


def main(n_sets: int = 10, *, reference: bool = False) -> dict:
    """Run the reseeded corpus; returns the totals. With ``reference`` the independent reference runs
    too, and the entries it is confident about that granchute leaves unresolved are listed."""
    total = {"entries": 0, "resolved": 0, "wrong": 0, "reference_confident": 0, "missed": 0}
    pulls: list[float] = []
    saved = corpus_test.CASES
    try:
        for s in range(n_sets):
            corpus_test.CASES = tuple(dataclasses.replace(c, gen={**c.gen, "seed": c.gen["seed"] + 1000 * s})
                                      for c in corpus.CASES)
            rows = corpus_test.corpus_rows(reference=reference)
            wrong = [(r["case"], r["k"], r["probes"]) for r in rows if r["wrong"]]
            far = [(r["case"], r["k"], r["probes"], c, round(r[c], 1)) for r in rows
                   for c in ("sigma_pull", "v_pull") if r[c] is not None and abs(r[c]) > 4]
            n_res = sum(r["v"] is not None for r in rows)
            print(f"seed set {s}: resolved {n_res} / {len(rows)}, wrong {wrong}, |pull| > 4: {far}")
            if reference:
                ref = [r for r in rows if r["ref"]]
                missed = [(r["case"], r["k"], r["probes"]) for r in ref if r["v"] is None]
                print(f"  reference confident {len(ref)}, of which granchute leaves unresolved {missed}")
                total["reference_confident"] += len(ref)
                total["missed"] += len(missed)
            total["entries"] += len(rows)
            total["resolved"] += n_res
            total["wrong"] += len(wrong)
            pulls += [r[c] for r in rows for c in ("sigma_pull", "v_pull") if r[c] is not None]
    finally:
        corpus_test.CASES = saved
    total["rms_pull"] = float(np.sqrt(np.mean(np.square(pulls))))
    total["max_abs_pull"] = float(np.max(np.abs(pulls)))
    print(total)
    return total


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--reference"]
    main(int(args[0]) if args else 10, reference="--reference" in sys.argv[1:])

"""A campaign's sweep: the CAMPAIGN.toml, its Cartesian product of runs, and their seeds.

A CAMPAIGN.toml has a ``[base]`` scene (the tables of a scene file) and a ``[sweep]`` whose lists
form a Cartesian product: ``theta_deg``, ``froude`` or ``h_mm`` set ``[flow]``, ``frequency_hz`` sets
``[forcing]`` (``docs/cli.md``, "Campaign TOML"); ``frequency_hz`` may instead be a list of lists,
one per entry of the swept ``froude`` or ``h_mm``, when each flow has its own frequencies. Each
run's scene is the base scene with the run's values given to
:meth:`granchute.scene.Scene.with_overrides`. A run's seed is derived from the base seed and the
run's index with ``numpy.random.SeedSequence``, so a resumed or distributed campaign gives the same
numbers.

An optional ``[linearity]`` table (``amplitude_factor`` or ``second_amplitude_mm``) repeats every run
at a second forcing amplitude. The repeats are indexed after every run of the product (which keeps
its indices and seeds), each on its own frequency chain; the reduction compares the two growth rates
of each point (:func:`granchute.campaign.fundamental_rows`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from granchute._fileio import load_toml
from granchute.errors import SceneError

__all__ = ["LINEARITY_KEYS", "SWEEP_KEYS", "Campaign", "RunSpec", "load_campaign", "run_seed"]

SWEEP_KEYS = ("theta_deg", "froude", "h_mm", "frequency_hz")
"""Keys a ``[sweep]`` may list (each a key of :meth:`granchute.scene.Scene.with_overrides`)."""

LINEARITY_KEYS = ("amplitude_factor", "second_amplitude_mm")
"""Keys of a ``[linearity]`` table: exactly one, the second forcing amplitude as a factor or in mm."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: a scene (base + overrides) with its index and seed.

    Attributes
    ----------
    index : int
        Position in the Cartesian product (stable across resumes).
    flow_key : tuple
        Identifies the flow (theta_deg, froude or h_mm): runs sharing it are chained in frequency.
    theta_deg : float
        Inclination [deg].
    froude, h_mm : float or None
        The swept flow parameter (one of them, or both None if the base scene fixes the flow).
    frequency_hz : float
        Forcing frequency [Hz].
    seed : int
        Seed of this run, derived from the base seed and the index.
    scene : dict
        The complete scene tables of this run (:meth:`granchute.scene.Scene.to_dict`).
    linearity_repeat : bool
        True for a repeat of a sweep point at the ``[linearity]`` amplitude.
    """

    index: int
    flow_key: tuple[Any, ...]
    theta_deg: float
    froude: float | None
    h_mm: float | None
    frequency_hz: float
    seed: int
    scene: dict[str, Any] = field(hash=False, compare=False)
    linearity_repeat: bool = False


def run_seed(base_seed: int, index: int) -> int:
    """Deterministic seed of run ``index`` from the campaign's base seed (SeedSequence entropy mixing)."""
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, dtype=np.uint32)[0])


@dataclass(frozen=True)
class Campaign:
    """A parsed CAMPAIGN.toml: the base scene and the sweep lists.

    Attributes
    ----------
    base : dict
        Scene tables (``flow``, ``forcing``, ``probes``, ``record``, optional ``detector``).
    sweep : dict
        Lists keyed by ``theta_deg``, ``froude`` or ``h_mm``, and ``frequency_hz`` (a list, or one
        list per swept flow).
    linearity : dict
        The ``[linearity]`` table (empty: no second amplitude).
    """

    base: dict[str, Any]
    sweep: dict[str, list[Any]]
    linearity: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in OUTDIR/campaign.json, compared on resume)."""
        doc: dict[str, Any] = {"base": self.base, "sweep": self.sweep}
        if self.linearity:
            doc["linearity"] = self.linearity
        return doc

    @property
    def base_seed(self) -> int:
        """The base seed, ``[record] seed`` (default 0)."""
        return int(self.base.get("record", {}).get("seed", 0))

    def _axes(self) -> tuple[list[float], str | None, list[float | None], list[list[float]]]:
        """The sweep's angles, swept flow key (or None), its values, and each flow's sorted frequencies."""
        if not self.sweep.get("theta_deg") and self.base.get("flow", {}).get("theta_deg") is None:
            raise SceneError("the campaign sets no theta_deg: give [sweep] theta_deg = [...] or [base] flow.theta_deg")
        if "froude" in self.sweep and "h_mm" in self.sweep:
            raise SceneError("sweep either froude or h_mm, not both")
        if not self.sweep.get("frequency_hz") and self.base.get("forcing", {}).get("frequency_hz") is None:
            raise SceneError("the campaign sets no forcing frequency: give [sweep] frequency_hz = [...]")
        thetas = [float(t) for t in self.sweep.get("theta_deg") or [self.base["flow"]["theta_deg"]]]
        flow_key = "froude" if "froude" in self.sweep else ("h_mm" if "h_mm" in self.sweep else None)
        flows: list[float | None] = list(self.sweep[flow_key]) if flow_key else [None]
        raw = self.sweep.get("frequency_hz") or [self.base["forcing"]["frequency_hz"]]
        if isinstance(raw[0], list):  # one list per flow
            if len(raw) != len(flows):
                raise SceneError(f"[sweep] frequency_hz holds {len(raw)} frequency lists for {len(flows)} flows: "
                                 f"give one list per entry of {flow_key or 'froude or h_mm'}, or one list for all")
            return thetas, flow_key, flows, [sorted(float(f) for f in fl) for fl in raw]
        return thetas, flow_key, flows, [sorted(float(f) for f in raw)] * len(flows)

    def runs(self) -> list[RunSpec]:
        """The Cartesian product of the sweep as run specifications, in a stable order.

        Raises
        ------
        SceneError
            When the sweep sets no angle or frequency, or a run's scene is invalid (the run is named).
        """
        from granchute.scene import load_scene

        thetas, flow_key, flows, freqs = self._axes()
        out = []
        template = None
        product = [(theta, flow, freq) for theta in thetas
                   for flow, fl in zip(flows, freqs, strict=True) for freq in fl]
        for index, (theta, flow, freq) in enumerate(product):
            seed = run_seed(self.base_seed, index)
            values: dict[str, Any] = {"theta_deg": theta, "frequency_hz": freq, "seed": seed}
            if flow_key is not None:
                values[flow_key] = flow
            try:
                if template is None:  # the base scene, completed by the first run's values
                    template = load_scene(self.base, **values)
                scene = template.with_overrides(**values)
            except SceneError as exc:
                raise SceneError(f"run {index} (theta_deg={theta:g}, frequency_hz={freq:g}): {exc}") from exc
            out.append(RunSpec(index=index, flow_key=(theta, flow_key, flow), theta_deg=theta,
                               froude=flow if flow_key == "froude" else None,
                               h_mm=flow if flow_key == "h_mm" else None, frequency_hz=freq, seed=seed,
                               scene=scene.to_dict()))
        return out + self._linearity_repeats(out)

    def _linearity_repeats(self, specs: list[RunSpec]) -> list[RunSpec]:
        """Every run again at the ``[linearity]`` amplitude, indexed after the product, one chain per flow."""
        from granchute.scene import load_scene

        if not self.linearity:
            return []
        base_mm = load_scene(specs[0].scene).amplitude_m * 1e3
        amp_mm = self.linearity.get("second_amplitude_mm", base_mm * self.linearity.get("amplitude_factor", 1.0))
        if math.isclose(amp_mm, base_mm, rel_tol=1e-9):
            raise SceneError(f"[linearity] gives the base amplitude {base_mm:g} mm again: choose another amplitude")
        out = []
        for s in specs:
            index, seed = len(specs) + s.index, run_seed(self.base_seed, len(specs) + s.index)
            try:
                scene = load_scene(s.scene).with_overrides(amplitude_mm=amp_mm, seed=seed)
            except SceneError as exc:
                raise SceneError(f"[linearity] amplitude {amp_mm:g} mm, run {index}: {exc}") from exc
            out.append(RunSpec(index=index, flow_key=(*s.flow_key, amp_mm), theta_deg=s.theta_deg, froude=s.froude,
                               h_mm=s.h_mm, frequency_hz=s.frequency_hz, seed=seed, scene=scene.to_dict(),
                               linearity_repeat=True))
        return out


def _linearity_table(table: Any, where: str) -> dict[str, float]:
    """The ``[linearity]`` table: one positive, finite second amplitude (factor or mm)."""
    if not isinstance(table, Mapping):
        raise SceneError(f"{where}: [linearity] must be a table, e.g. [linearity] amplitude_factor = 0.5")
    keys = sorted(table)
    if len(keys) != 1 or keys[0] not in LINEARITY_KEYS:
        raise SceneError(f"{where}: [linearity] takes exactly one of {list(LINEARITY_KEYS)}, not {keys}")
    value = table[keys[0]]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise SceneError(f"{where}: [linearity] {keys[0]} = {value!r} must be a positive number")
    return {keys[0]: float(value)}


def _check_finite(obj: Any, path: str, where: str) -> None:
    """Refuse NaN or infinity anywhere in a campaign's tables."""
    if isinstance(obj, float) and not math.isfinite(obj):
        raise SceneError(f"{where}: {path} = {obj!r} is not a finite number")
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            _check_finite(v, f"{path}.{k}", where)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{path}[{i}]", where)


def _sweep_lists(sweep: Mapping[str, Any], where: str) -> dict[str, list[Any]]:
    """The ``[sweep]`` lists as floats, refusing unknown keys and non-numeric or empty lists.

    ``frequency_hz`` may be a list of lists (one per swept flow); each inner list is checked the same way.
    """
    if not isinstance(sweep, Mapping):
        raise SceneError(f"{where}: sweep = {sweep!r} must be a [sweep] table of lists, e.g. froude = [0.8, 1.0]")
    unknown = sorted(set(sweep) - set(SWEEP_KEYS))
    if unknown:
        raise SceneError(f"{where}: unknown [sweep] keys {unknown}; known are {list(SWEEP_KEYS)}")
    clean: dict[str, list[Any]] = {}
    for key, raw in sweep.items():
        vals = raw if isinstance(raw, list) else [raw]
        if key == "frequency_hz" and vals and any(isinstance(v, list) for v in vals):
            if not all(isinstance(v, list) for v in vals):
                raise SceneError(f"{where}: [sweep] frequency_hz = {vals!r} mixes numbers and lists: give one "
                                 f"list for all flows, or one list per flow")
            clean[key] = [_sweep_lists({"frequency_hz": v}, where)["frequency_hz"] for v in vals]
            continue
        try:
            clean[key] = [float(v) for v in vals]
        except (TypeError, ValueError) as exc:
            raise SceneError(f"{where}: [sweep] {key} = {vals!r} must be a list of numbers") from exc
        if not clean[key] or not all(math.isfinite(v) for v in clean[key]):
            raise SceneError(f"{where}: [sweep] {key} = {vals!r} must be a non-empty list of finite numbers")
    return clean


def load_campaign(source: str | Path | Mapping[str, Any]) -> Campaign:
    """Parse and check a CAMPAIGN.toml (a path or an already-parsed mapping; ``docs/cli.md``).

    Raises
    ------
    SceneError
        For a missing ``[base]`` or ``[sweep]``, unknown sweep keys, or non-numeric lists.
    """
    if isinstance(source, Mapping):
        doc: dict[str, Any] = dict(source)
        where = "campaign"
    else:
        where = str(source)
        doc = load_toml(source, what="campaign")
    if "base" not in doc or not isinstance(doc["base"], Mapping):
        raise SceneError(f"{where}: no [base] table (the scene used for every run)")
    clean = _sweep_lists(doc.get("sweep", {}), where)
    _check_finite(doc["base"], "base", where)
    extra = sorted(set(doc) - {"base", "sweep", "linearity"})
    if extra:
        raise SceneError(f"{where}: unknown top-level tables {extra}; a campaign has [base], [sweep] and [linearity]")
    linearity = _linearity_table(doc["linearity"], where) if "linearity" in doc else {}
    if linearity:  # the reduction pairs runs by (flow, frequency): each point once
        for key, vals in clean.items():
            for lst in (vals if vals and isinstance(vals[0], list) else [vals]):  # per-flow frequency lists
                if len(set(lst)) < len(lst):
                    raise SceneError(f"{where}: [sweep] {key} = {lst} lists a value twice; give each once")
    return Campaign(base=json.loads(json.dumps(doc["base"])), sweep=clean, linearity=linearity)

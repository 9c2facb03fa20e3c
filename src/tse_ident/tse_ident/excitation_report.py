"""Report of the excitation scenarios ``rbs_speed`` and ``rbs_feed``: identify from the bag.

The scenario runner hands the finished run (:class:`tse_bringup.scenario_runner.ScenarioRun`)
to :func:`speed_excitation_report` or :func:`feed_excitation_report`. Each reads the bag the
recorder wrote, cuts the experiment window out of it (from the excitation start, taken from the
``excitation/metadata`` message, to the end of the record), preprocesses like the thesis
(sec. 4.5.5, 4.6.2, 5.4: input transform, EWMA on the output at the raw 10 Hz, anti-aliased
downsampling, linear detrend), estimates on the first half and validates on the whole record
and on the second half (eq. 4.8), and writes into ``<run_dir>/ident/``:

* ``<channel>.json``: the selected :class:`~tse_ident.pem.PolyModel` with its recipe, the
  candidate table and the nominal operating point (what :mod:`tse_ident.end_to_end` combines
  into the 2x2 model file);
* ``<channel>/report.md`` and its figures (:func:`tse_ident.report.write_report`);
* ``model_<scenario>.yaml``: a tse-model/1 file of the channels of this one input;
* ``<scenario>_ident.png``: measured vs simulated outputs of the channels (run figure).

Channels (thesis sec. 3 of THESIS.md)

==========  ===============  ====================  ======  ================================
key         output <- input  transform, EWMA       thesis  candidates (``armax(na,nb,nc,nk)
                                                           @ts``; the thesis's first)
==========  ===============  ====================  ======  ================================
tm_speed    T_m <- N         N^1.8, unfiltered     4.13    (2,2,2,1)@1s, (2,2,2,1)@2s,
                                                           (1,2,2,1)@1s
pm_speed    P_m <- N         N^-0.2, alpha 0.03    4.14    (3,2,2,1)@1s, (2,2,2,1)@1s
pm_feed     P_m <- F         identity, alpha 0.03  5.4     (2,2,1,25)@1s, (2,2,2,25)@1s,
                                                           (2,2,1,13)@2s, (1,2,1,25)@1s
tm_feed     T_m <- F         identity, unfiltered  5.7     (2,2,1,29)@2s, (2,2,1,57)@1s,
                                                           (1,2,1,57)@1s, (1,1,1,57)@1s
==========  ===============  ====================  ======  ================================

The filters follow what the MPC sees in the closed loop (T_m unfiltered as in ch. 4 and
6, P_m through the ``ewma_filter`` node's alpha = 0.03 at 10 Hz, the ch. 4 value), so the
identified dynamics include exactly the filter the controller works through.

Dead times. By default (``delays='physics'``) the candidates carry the thesis's physical
ones (ZOH sample plus 24 s for P_m/F, 56 s for T_m/F). Every fit also runs the toolbox's
ARX delay search (:func:`tse_ident.order_search.delay_search`, like MATLAB ``delayest``) on
the estimation half, over the recipe's ``delay_range_s``, and reports what it found beside
the physics value (``delay_search`` in the fit's metadata and summary). With
``delays='search'`` the candidates take the found delay instead: the identification then
finds its dead times from the data alone. As in the thesis (T_m/N: first significant
impulse lag 7, physics nk = 1), the ARX estimate can come out long, by the slow dynamics,
the filter and the short B polynomial; the report says by how much.

Model choice (thesis sec. 4.3: fit, parsimony) among each channel's candidates: the highest
fit on the second half (not used for estimation) among the *admissible* models; within
``tie_percent`` the fewer parameters win, then the earlier (thesis) candidate. Admissible:
stable; no pole on the negative real axis (no continuous equivalent, the MPC cannot resample
it); time constants of at least ``min_time_constant_s`` (faster modes are not resolved at the
controller's 1 s sample time); a channel sampled at another ``ts`` than the MPC's must
have a ZOH continuous equivalent. When no candidate is admissible, the best fit is kept and
flagged (``admissible: false``).
"""
from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import d2c, dc_gain
from .errors import ConversionError, DataError, IdentificationError
from .model_export import ExportEntry, write_model_file
from .order_search import delay_search
from .pem import ModelOrders, PolyModel, estimate
from .preprocess import Pipeline, Prepared, Transform
from .records import IdData, Series, align, read_bag_strings, restamp_bursts
from .thesis_models import CASES
from .validation import compare

__all__ = [
    'Candidate',
    'ChannelFit',
    'DELAY_MODES',
    'ChannelRecipe',
    'ExperimentRecord',
    'FEED_CHANNELS',
    'RECIPES',
    'SPEED_CHANNELS',
    'SelectionRule',
    'admissibility',
    'feed_excitation_fits',
    'feed_excitation_report',
    'fit_channel',
    'identify_record',
    'load_experiment',
    'load_fits',
    'save_fit',
    'search_delay',
    'speed_excitation_fits',
    'speed_excitation_report',
]

RAW_TS = 0.1                    # s, the simulator's (and sensors') 10 Hz
METADATA_TOPIC = 'excitation/metadata'
NOMINAL_WINDOW_S = 50.0         # s before the excitation start averaged for the nominal point
MAX_GAP_S = 60.0                # s, longest gap in a recorded channel bridged by interpolation
MAX_MISSING_FRACTION = 0.10     # refuse a record with more of a channel's samples missing
TOPICS = {'screw_speed': 'drive/screw_speed', 'feed_rate': 'feeder/feed_rate',
          'melt_temperature': 'die/melt_temperature', 'melt_pressure': 'die/melt_pressure'}
#: ``physics``: the candidates' own (thesis) delays; ``search``: the ARX delay search's.
DELAY_MODES = ('physics', 'search')


@dataclass(frozen=True)
class Candidate:
    """One model structure to try: orders at a sample time (s)."""

    orders: ModelOrders
    ts: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ts) and self.ts > 0.0):
            raise ValueError(f'ts must be a positive number of seconds, got {self.ts!r}')

    @property
    def label(self) -> str:
        return f'{self.orders.label}@{self.ts:g}s'


def _armax(na: int, nb: int, nc: int, nk: int, ts: float) -> Candidate:
    return Candidate(ModelOrders('armax', na=na, nb=nb, nc=nc, nk=nk), ts)


@dataclass(frozen=True)
class ChannelRecipe:
    """How one channel is identified.

    Attributes
    ----------
    key : str
        Short name (``tm_speed`` ...), file stem in ``ident/``.
    input_name, output_name : str
        Signal names of the model file (``screw_speed``, ``melt_temperature`` ...); the topics
        are :data:`TOPICS` of these.
    transform : Transform
        Input transform (eq. 4.5, 4.7).
    ewma_alpha : float or None
        EWMA weight on the output at 10 Hz (eq. 4.11); None: unfiltered.
    candidates : tuple of Candidate
        Structures tried, the thesis's first.
    thesis_case : str
        Key of :data:`tse_ident.thesis_models.CASES`: the thesis's discrete model and fit.
    thesis_tf : ((float, ...), (float, ...))
        Its continuous ZOH form (eq. 6.5-6.8: num, den in descending powers of s), which the
        simulator and the thesis MPC model use; its DC gain is the reference gain.
    in_mpc : bool
        Part of the thesis's 2x2 G = [[g11, g12], [0, g22]].
    delay_range_s : (float, float)
        Dead times (s, without the ZOH sample) the delay search tries.
    """

    key: str
    input_name: str
    output_name: str
    transform: Transform
    ewma_alpha: float | None
    candidates: tuple[Candidate, ...]
    thesis_case: str
    thesis_tf: tuple[tuple[float, ...], tuple[float, ...]]
    in_mpc: bool = True
    delay_range_s: tuple[float, float] = (0.0, 30.0)

    def __post_init__(self) -> None:
        if not self.candidates:
            raise ValueError(f'{self.key}: candidates must not be empty')
        lo, hi = self.delay_range_s
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
            raise ValueError(f'{self.key}: delay_range_s must be 0 <= lo < hi (s), got '
                             f'{self.delay_range_s}')
        for name in (self.input_name, self.output_name):
            if name not in TOPICS:
                raise ValueError(f'{self.key}: signal {name!r} is not one of {sorted(TOPICS)}')
        if self.ewma_alpha is not None and not 0.0 < self.ewma_alpha <= 1.0:
            raise ValueError(f'{self.key}: ewma_alpha must be in (0, 1], got {self.ewma_alpha}')
        if self.thesis_case not in CASES:
            raise ValueError(f'{self.key}: thesis_case {self.thesis_case!r} unknown')

    def pipeline(self, ts: float) -> Pipeline:
        return Pipeline(input=TOPICS[self.input_name], output=TOPICS[self.output_name],
                        transform=self.transform, ewma_alpha_output=self.ewma_alpha, ts=ts)

    @property
    def thesis_gain(self) -> float:
        """DC gain of eq. 6.5-6.8 (output units per model-input unit), ``num(0)/den(0)``."""
        num, den = self.thesis_tf
        return float(num[-1] / den[-1])


# eq. 6.5-6.8 (THESIS.md sec. 3): the continuous forms the simulator is built from
_G11 = ((-6.972e-6, 4.367e-6), (1.0, 0.1586, 0.003288))
_G_PN = ((-89.23, -191.3, 2.259), (1.0, 0.4518, 0.05643, 0.002522))
_G12 = ((-1.7e-4, 9.7e-4), (1.0, 0.265, 0.002571))
_G22 = ((-0.2341, 0.6405), (1.0, 0.2116, 0.01437))

RECIPES: dict[str, ChannelRecipe] = {
    'tm_speed': ChannelRecipe(
        'tm_speed', 'screw_speed', 'melt_temperature', Transform('power', 1.8), None,
        (_armax(2, 2, 2, 1, 1.0), _armax(2, 2, 2, 1, 2.0), _armax(1, 2, 2, 1, 1.0)), 'eq4.13',
        _G11),
    'pm_speed': ChannelRecipe(
        'pm_speed', 'screw_speed', 'melt_pressure', Transform('power', -0.2), 0.03,
        (_armax(3, 2, 2, 1, 1.0), _armax(2, 2, 2, 1, 1.0)), 'eq4.14', _G_PN, in_mpc=False),
    'pm_feed': ChannelRecipe(
        'pm_feed', 'feed_rate', 'melt_pressure', Transform(), 0.03,
        (_armax(2, 2, 1, 25, 1.0), _armax(2, 2, 2, 25, 1.0), _armax(2, 2, 1, 13, 2.0),
         _armax(1, 2, 1, 25, 1.0)), 'eq5.4', _G22, delay_range_s=(0.0, 60.0)),
    'tm_feed': ChannelRecipe(
        'tm_feed', 'feed_rate', 'melt_temperature', Transform(), None,
        (_armax(2, 2, 1, 29, 2.0), _armax(2, 2, 1, 57, 1.0), _armax(1, 2, 1, 57, 1.0),
         _armax(1, 1, 1, 57, 1.0)), 'eq5.7', _G12, delay_range_s=(0.0, 120.0)),
}
SPEED_CHANNELS = ('tm_speed', 'pm_speed')
FEED_CHANNELS = ('pm_feed', 'tm_feed')


@dataclass(frozen=True)
class SelectionRule:
    """Which candidate models may go to the MPC, and how ties are broken.

    Attributes
    ----------
    mpc_ts : float
        Controller sample time (s); a channel at another ts must convert to continuous time.
    min_time_constant_s : float
        Shortest admissible time constant ``-ts / ln|z|`` of a pole (s).
    tie_percent : float
        Validation fits closer than this (percentage points) count as equal.
    """

    mpc_ts: float = 1.0
    min_time_constant_s: float = 4.0
    tie_percent: float = 0.5

    def __post_init__(self) -> None:
        for name in ('mpc_ts', 'min_time_constant_s', 'tie_percent'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0) or (name == 'mpc_ts' and v == 0.0):
                raise ValueError(f'{name} must be a finite number >= 0 (mpc_ts > 0), got {v!r}')


def admissibility(model: PolyModel, rule: SelectionRule = SelectionRule()) -> str | None:
    """Why ``model`` may not go to the MPC (see module docstring), or None if it may."""
    poles = np.roots(np.convolve(model.A, model.F)) if model.na + model.nf else np.zeros(0)
    for p in poles:
        r = abs(p)
        if r >= 1.0:
            return f'unstable pole {p:.4g}'
        if abs(p.imag) <= 1e-12 * max(r, 1.0) and p.real <= 0.0:
            return f'pole {p.real:.4g} on the non-positive real axis'
        tau = -model.ts / math.log(r)
        if tau < rule.min_time_constant_s:
            return f'time constant {tau:.3g} s < {rule.min_time_constant_s:g} s (pole {p:.4g})'
    if abs(model.ts - rule.mpc_ts) > 1e-9 * rule.mpc_ts:
        try:
            d2c(model)
        except ConversionError as exc:
            return f'no continuous equivalent for resampling to {rule.mpc_ts:g} s: {exc}'
    return None


@dataclass(frozen=True, eq=False)
class ExperimentRecord:
    """The experiment cut out of a bag.

    Attributes
    ----------
    data : IdData
        Measured screw speed, feed rate, T_m and P_m at 10 Hz (topic names as signal names),
        from the excitation start to the end of the record.
    nominal : dict
        Signal name (``screw_speed`` ...) -> mean over the :data:`NOMINAL_WINDOW_S` before
        the excitation start (rpm, kg/h, degC, psi).
    metadata : dict
        The last ``excitation/metadata`` message (sequence, limits, final state).
    bag : str
    gaps : dict
        Per topic: intervals longer than 1.5 samples inside the window (count, seconds
        missing, longest), bridged by linear interpolation up to :data:`MAX_GAP_S` each and
        :data:`MAX_MISSING_FRACTION` in all (the recorder can lose bursts at 100x real time).
    """

    data: IdData
    nominal: Mapping[str, float]
    metadata: Mapping[str, Any]
    bag: str
    gaps: Mapping[str, Mapping[str, float]] = field(default_factory=dict)


def _read_series(bag: Path, topics: Sequence[str]) -> dict[str, Series]:
    """Float64 topics as :class:`Series`, bursts of equal stamps re-timed (restamp_bursts)."""
    from tse_bringup.bag_reader import BagReadError, read_bag_series

    try:
        raw = read_bag_series(bag, topics, strict=True)
    except BagReadError as exc:
        raise DataError(f'{bag}: {exc}') from None
    out = {}
    for topic in topics:
        t_ns, v = raw[topic]
        if t_ns.size == 0:
            raise DataError(f'{bag}: topic {topic!r} has no messages')
        t, keep = restamp_bursts(t_ns * 1e-9, RAW_TS)
        out[topic] = Series(topic, t, v[keep])
    return out


def load_experiment(bag: str | Path) -> ExperimentRecord:
    """Read the measured signals and the excitation metadata of an excitation run's bag.

    Raises
    ------
    DataError
        No excitation metadata in the bag, the excitation never started or was aborted, or
        the record is too short / has gaps (from :func:`tse_ident.records.align`).
    """
    bag = Path(bag)
    try:
        metas = [json.loads(text) for _t, text in read_bag_strings(bag, METADATA_TOPIC)]
    except (KeyError, ValueError) as exc:
        raise DataError(f'{bag}: no readable {METADATA_TOPIC}: {exc}') from None
    started = [m for m in metas if m.get('t_start_s') is not None]
    if not started:
        raise DataError(f'{bag}: the excitation never started (no {METADATA_TOPIC} with '
                        't_start_s)')
    meta = started[-1]
    if meta.get('state') == 'aborted':
        raise DataError(f'{bag}: the excitation was aborted: {meta.get("reason")}')
    t_start = float(meta['t_start_s'])
    series = _read_series(bag, list(TOPICS.values()))
    t_end = min(float(s.t[-1]) for s in series.values())
    data = align(series, RAW_TS, t_start=t_start, t_end=t_end, method='linear',
                 max_gap_s=MAX_GAP_S)
    gaps = {}
    for topic, s in series.items():
        inside = s.t[(s.t >= t_start) & (s.t <= t_end)]
        d = np.diff(inside)
        big = d[d > 1.5 * RAW_TS]
        gaps[topic] = {'count': int(big.size), 'missing_s': round(float(np.sum(big)), 2),
                       'longest_s': round(float(big.max()), 2) if big.size else 0.0}
        if np.sum(big) > MAX_MISSING_FRACTION * (t_end - t_start):
            raise DataError(f'{bag}: {topic} misses {np.sum(big):.1f} s of the '
                            f'{t_end - t_start:.0f} s experiment (> {MAX_MISSING_FRACTION:.0%})')
    nominal = {}
    for name, topic in TOPICS.items():
        s = series[topic]
        sel = (s.t >= t_start - NOMINAL_WINDOW_S) & (s.t < t_start) & np.isfinite(s.values)
        if not sel.any():
            raise DataError(f'{bag}: no {topic} samples in the {NOMINAL_WINDOW_S:g} s before '
                            f'the excitation start at {t_start:g} s')
        nominal[name] = float(np.mean(s.values[sel]))
    return ExperimentRecord(data, nominal, meta, str(bag), gaps)


@dataclass(frozen=True, eq=False)
class ChannelFit:
    """The identified model of one channel with its scores.

    Attributes
    ----------
    recipe : ChannelRecipe
    model : PolyModel
        Selected model; ``fit_percent`` is eq. 4.8 over the whole record (as the thesis
        reports it), ``metadata`` holds the pipeline, nominal point and scores.
    prepared : Prepared or None
        Preprocessed record at ``model.ts`` (None when loaded from a file).
    fit_validation_percent : float
        Eq. 4.8 on the second half only (data not used for estimation).
    admissible : bool
    candidates : tuple of dict
        Per candidate: label, fits, AIC, gain, parameter count, reason if not admissible.
    input_nominal, output_nominal : float
        Physical nominal values (rpm or kg/h; degC or psi).
    """

    recipe: ChannelRecipe
    model: PolyModel
    prepared: Prepared | None
    fit_validation_percent: float
    admissible: bool
    candidates: tuple[dict[str, Any], ...]
    input_nominal: float
    output_nominal: float

    @property
    def gain(self) -> float:
        return dc_gain(self.model)

    @property
    def dead_time_s(self) -> float:
        """Dead time of the selected model, s: ``(nk - 1) ts`` (nk counts the ZOH sample)."""
        return (self.model.nk - 1) * self.model.ts

    def summary(self) -> dict[str, Any]:
        """JSON-ready scores (metrics of the scenario)."""
        thesis = self.recipe.thesis_gain
        return {'model': f'{self.model.label}@{self.model.ts:g}s',
                'dead_time_s': self.dead_time_s,
                'delay_search': self.model.metadata.get('delay_search'),
                'fit_percent': round(float(self.model.fit_percent), 2),
                'fit_validation_percent': round(self.fit_validation_percent, 2),
                'fit_one_step_percent': round(float(self.model.fit_one_step_percent), 2),
                'gain': self.gain, 'thesis_gain': thesis, 'gain_ratio': self.gain / thesis,
                'thesis_fit_percent': CASES[self.recipe.thesis_case].fit_percent,
                'admissible': self.admissible}

    def export_entry(self, input_nominal: float | None = None,
                     output_nominal: float | None = None) -> ExportEntry:
        """The model-file entry (discrete form at the model's own ts)."""
        r = self.recipe
        return ExportEntry(model=self.model, input_name=r.input_name, output_name=r.output_name,
                           input_nominal=self.input_nominal if input_nominal is None
                           else input_nominal,
                           output_nominal=self.output_nominal if output_nominal is None
                           else output_nominal, transform=r.transform)


def search_delay(record: ExperimentRecord, recipe: ChannelRecipe, *,
                 estimation_fraction: float = 0.5) -> dict[str, Any]:
    """Dead time of ``recipe``'s channel found by the ARX delay search, beside the physics one.

    The search (:func:`tse_ident.order_search.delay_search`: lowest ARX(na, nb, nk) loss,
    compared on the same samples) runs on the estimation part of the record, preprocessed as
    for the recipe's first candidate, with that candidate's na, nb and ts, over
    ``recipe.delay_range_s``. Delays count the ZOH sample: dead time = (nk - 1) ts.

    Returns
    -------
    dict
        ``ts`` (s), ``nk_found`` / ``dead_time_found_s``, ``nk_physics`` /
        ``dead_time_physics_s`` (the first candidate's), ``range_s``, ``arx`` (orders
        label), ``loss_found`` / ``loss_physics`` (ARX loss at each), ``difference_s``
        (found - physics).
    """
    cand = recipe.candidates[0]
    prep = recipe.pipeline(cand.ts).run(record.data)
    k = int(round(prep.y.size * estimation_fraction))
    lo, hi = recipe.delay_range_s
    o = cand.orders
    nks = range(1 + int(math.floor(lo / cand.ts)), 2 + int(math.ceil(hi / cand.ts)))
    nk, losses = delay_search(prep.y[:k], prep.u[:k], nks, na=max(o.na, 1), nb=max(o.nb, 1),
                              ts=cand.ts)
    found, physics = (nk - 1) * cand.ts, (o.nk - 1) * cand.ts
    return {'ts': cand.ts, 'nk_found': int(nk), 'dead_time_found_s': found,
            'nk_physics': int(o.nk), 'dead_time_physics_s': physics, 'range_s': [lo, hi],
            'arx': f'arx({max(o.na, 1)},{max(o.nb, 1)},nk)', 'loss_found': float(losses[nk]),
            'loss_physics': float(losses[o.nk]) if o.nk in losses else None,
            'difference_s': found - physics}


def _with_dead_time(cand: Candidate, dead_time_s: float) -> Candidate:
    """``cand`` with its nk set to ``dead_time_s`` at its own ts (plus the ZOH sample)."""
    nk = 1 + int(round(dead_time_s / cand.ts))
    return Candidate(dataclasses.replace(cand.orders, nk=nk), cand.ts)


def fit_channel(record: ExperimentRecord, recipe: ChannelRecipe,
                rule: SelectionRule = SelectionRule(), *,
                estimation_fraction: float = 0.5, delays: str = 'physics') -> ChannelFit:
    """Estimate every candidate of ``recipe`` on ``record`` and select one (module docstring).

    Parameters
    ----------
    record : ExperimentRecord
    recipe : ChannelRecipe
    rule : SelectionRule
    estimation_fraction : float
        Leading part of the record used for estimation (thesis: the first half).
    delays : {'physics', 'search'}
        The candidates' dead times: the recipe's (thesis) ones, or the one
        :func:`search_delay` finds (every candidate at its own ts). The search runs and is
        reported (``metadata['delay_search']``, with ``used``) either way.

    Raises
    ------
    IdentificationError
        No candidate could be estimated (the reasons are listed).
    """
    if not 0.0 < estimation_fraction < 1.0:
        raise ValueError(f'estimation_fraction must be in (0, 1), got {estimation_fraction}')
    if delays not in DELAY_MODES:
        raise ValueError(f'delays must be one of {DELAY_MODES}, got {delays!r}')
    try:
        found = search_delay(record, recipe, estimation_fraction=estimation_fraction)
    except (DataError, IdentificationError, np.linalg.LinAlgError, ValueError) as exc:
        if delays == 'search':
            raise IdentificationError(f'{recipe.key}: delay search failed: {exc}') from exc
        found = {'error': f'{type(exc).__name__}: {exc}'}
    found['used'] = delays == 'search'
    candidates = recipe.candidates
    if delays == 'search':
        candidates = tuple(dict.fromkeys(_with_dead_time(c, found['dead_time_found_s'])
                                         for c in candidates))
    rows: list[dict[str, Any]] = []
    fitted: list[tuple[PolyModel, Prepared, float, str | None]] = []
    for cand in candidates:
        pipe = recipe.pipeline(cand.ts)
        row: dict[str, Any] = {'candidate': cand.label, 'n_params': cand.orders.n_params}
        try:
            prep = pipe.run(record.data)
            k = int(round(prep.y.size * estimation_fraction))
            meta = {'recipe': recipe.key, 'pipeline': pipe.to_dict(), 'source': record.bag,
                    'estimation': {'start': 0, 'stop': k}, 'u_mean': prep.u_mean,
                    'y_mean': prep.y_mean, 't0': prep.t0}
            model = estimate(prep.y[:k], prep.u[:k], cand.orders, cand.ts,
                             input_name=pipe.input, output_name=pipe.output, metadata=meta)
            whole = compare(model, prep.y, prep.u)
            later = compare(model, prep.y, prep.u, start=k)
        except (DataError, IdentificationError, ValueError) as exc:
            row['error'] = f'{type(exc).__name__}: {exc}'
            rows.append(row)
            continue
        model = model.replace(fit_percent=whole.fit_percent,
                              fit_one_step_percent=whole.fit_one_step_percent)
        reason = admissibility(model, rule)
        row.update({'fit_percent': whole.fit_percent, 'fit_validation_percent':
                    later.fit_percent, 'aic': model.aic, 'gain': dc_gain(model),
                    'admissible': reason is None, 'reason': reason or ''})
        rows.append(row)
        fitted.append((model, prep, later.fit_percent, reason))
    if not fitted:
        raise IdentificationError(f'{recipe.key}: no candidate could be estimated: ' +
                                  '; '.join(f"{r['candidate']}: {r['error']}" for r in rows))
    pool = [f for f in fitted if f[3] is None] or fitted
    best_fit = max(f[2] for f in pool)
    close = [f for f in pool if f[2] >= best_fit - rule.tie_percent]
    model, prep, val_fit, reason = min(close, key=lambda f: f[0].n_params)  # stable: earlier
    for r in rows:
        r['selected'] = r['candidate'] == f'{model.label}@{model.ts:g}s'
    nom_in = record.nominal[recipe.input_name]
    nom_out = record.nominal[recipe.output_name]
    model = model.replace(metadata={**model.metadata, 'input_nominal': nom_in,
                                    'output_nominal': nom_out,
                                    'fit_validation_percent': val_fit,
                                    'admissible': reason is None, 'candidates': rows,
                                    'delay_search': found,
                                    'selection_rule': {'mpc_ts': rule.mpc_ts,
                                                       'min_time_constant_s':
                                                       rule.min_time_constant_s,
                                                       'tie_percent': rule.tie_percent}})
    return ChannelFit(recipe, model, prep, float(val_fit), reason is None, tuple(rows),
                      nom_in, nom_out)


def save_fit(fit: ChannelFit, path: str | Path) -> Path:
    """Write the fit's model (with everything :func:`load_fits` needs) as JSON."""
    path = Path(path)
    path.write_text(fit.model.to_json(indent=1) + '\n', encoding='utf-8')
    return path


def load_fits(ident_dir: str | Path) -> dict[str, ChannelFit]:
    """Channel key -> fit of every ``<key>.json`` in a run's ``ident/`` directory.

    Raises
    ------
    DataError
        A file is not a model written by :func:`save_fit`.
    """
    out = {}
    for p in sorted(Path(ident_dir).glob('*.json')):
        try:
            model = PolyModel.from_json(p.read_text(encoding='utf-8'))
            meta = model.metadata
            recipe = RECIPES[meta['recipe']]
            fit = ChannelFit(recipe, model, None, float(meta['fit_validation_percent']),
                             bool(meta['admissible']), tuple(meta.get('candidates', ())),
                             float(meta['input_nominal']), float(meta['output_nominal']))
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f'{p}: not a channel fit of tse_ident.excitation_report ({exc})') \
                from None
        out[recipe.key] = fit
    return out


def _figure(fits: Sequence[ChannelFit], record: ExperimentRecord, path: Path,
            title: str) -> Path:
    """Measured vs simulated output of each channel over the experiment, and the input."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from .pem import simulate

    fig, axes = plt.subplots(len(fits) + 1, 1, figsize=(10, 2.6 * (len(fits) + 1)),
                             sharex=True)
    units = {'melt_temperature': 'degC', 'melt_pressure': 'psi', 'screw_speed': 'rpm',
             'feed_rate': 'kg/h'}
    for ax, f in zip(axes, fits):
        p = f.prepared
        t = p.t0 + np.arange(p.y.size) * p.ts
        k = f.model.metadata['estimation']['stop']
        ax.plot(t / 60, p.y, color='0.45', lw=0.7, label='measured (detrended)')
        ax.plot(t / 60, simulate(f.model, p.u), 'r', lw=1.1,
                label=f'{f.model.label} @ {f.model.ts:g} s: fit {f.model.fit_percent:.1f} % '
                f'(second half {f.fit_validation_percent:.1f} %)')
        ax.axvline(t[min(k, t.size - 1)] / 60, color='k', ls=':', lw=0.8)
        ax.set_ylabel(f"{f.recipe.output_name}' ({units[f.recipe.output_name]})", fontsize=8)
        ax.legend(fontsize=7, loc='upper right')
    name = fits[0].recipe.input_name
    axes[-1].plot(record.data.t / 60, record.data[TOPICS[name]], color='g', lw=0.8)
    axes[-1].set_ylabel(f'{name} ({units[name]})', fontsize=8)
    axes[-1].set_xlabel('sim time (min)')
    axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def identify_record(record: ExperimentRecord, channels: Sequence[str], out_dir: str | Path, *,
                    name: str, rule: SelectionRule = SelectionRule(), reports: bool = True,
                    delays: str = 'physics'
                    ) -> tuple[dict[str, ChannelFit], dict[str, Any], list[Path]]:
    """Fit ``channels`` on ``record``; write fits, reports, the model file and the figure.

    ``delays``: see :func:`fit_channel`.

    Returns
    -------
    fits : dict
        Channel key -> ChannelFit.
    metrics : dict
        Per channel :meth:`ChannelFit.summary`, the nominal point, the model file path.
    figures : list of Path
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fits = {key: fit_channel(record, RECIPES[key], rule, delays=delays) for key in channels}
    figures = []
    for key, f in fits.items():
        save_fit(f, out / f'{key}.json')
        if reports:
            from .report import write_report
            write_report(f.model, f.prepared.y, f.prepared.u, out / key,
                         title=f'{key}: {f.recipe.output_name} from {f.recipe.input_name} '
                         f'({record.bag})', estimation_stop=f.model.metadata['estimation']
                         ['stop'])
    # one transform per input in a model file: only the channels of the MPC's G go in
    # (P_m/N^-0.2 stays in its JSON and report, as the thesis leaves it out of G)
    model_path = out / f'model_{name}.yaml'
    write_model_file(model_path, [f.export_entry() for f in fits.values() if f.recipe.in_mpc],
                     name=name,
                     ts=rule.mpc_ts, description=f'channels identified from {record.bag}',
                     provenance={'bag': record.bag, 'scenario': name})
    figures.append(_figure(list(fits.values()), record, out.parent / f'{name}_ident.png',
                           f'{name}: identification on the simulated ZSK-25'))
    seq = record.metadata['channels'][0]['sequence']
    metrics = {'channels': {k: f.summary() for k, f in fits.items()},
               'nominal': {k: round(v, 4) for k, v in record.nominal.items()},
               'excitation': {'topic': record.metadata['channels'][0]['topic'],
                              'n_values': seq['n_values'], 'hold_s': seq['hold_s'],
                              'design': seq.get('design', {}),
                              'state': record.metadata.get('state'),
                              't_start_s': record.metadata.get('t_start_s')},
               'record_s': round(record.data.n * record.data.ts, 1),
               'gaps': record.gaps,
               'model_file': str(model_path)}
    return fits, metrics, figures


def _report(run: Any, channels: Sequence[str], reports: bool = True) -> dict[str, Any]:
    record = load_experiment(run.bag_path)
    _fits, metrics, figures = identify_record(record, channels, Path(run.run_dir) / 'ident',
                                              name=run.scenario.name, reports=reports)
    run.figures.extend(figures)
    return metrics


def speed_excitation_report(run: Any) -> dict[str, Any]:
    """Report of ``rbs_speed``: T_m/N^1.8 (eq. 4.13) and P_m/N^-0.2 (eq. 4.14)."""
    return _report(run, SPEED_CHANNELS)


def feed_excitation_report(run: Any) -> dict[str, Any]:
    """Report of ``rbs_feed``: P_m/F (eq. 5.4) and T_m/F (eq. 5.7)."""
    return _report(run, FEED_CHANNELS)


def speed_excitation_fits(run: Any) -> dict[str, Any]:
    """:func:`speed_excitation_report` without the per-channel Markdown reports (quick)."""
    return _report(run, SPEED_CHANNELS, reports=False)


def feed_excitation_fits(run: Any) -> dict[str, Any]:
    """:func:`feed_excitation_report` without the per-channel Markdown reports (quick)."""
    return _report(run, FEED_CHANNELS, reports=False)

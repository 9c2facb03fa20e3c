"""Identification end to end on the full node graph, and the 2x2 model file combiner.

The chain of the issue, each step a scenario of :mod:`tse_bringup.scenario_runner` (every node
its own process, accelerated sim time):

1. ``rbs_speed`` and ``rbs_feed`` (graph ``ident_excitation``): RBS into the screw speed,
   then into the feed rate; their report (:mod:`tse_ident.excitation_report`) fits the channels
   of that input from the bag;
2. :func:`combine_runs`: the fits of both runs -> ONE tse-model/1 file of the thesis's
   G = [[g11, g12], [0, g22]] (T_m/N^1.8 from the speed run; T_m/F and P_m/F from the feed
   run: with one input excited the other is constant, so no run alone gives the 2x2), checked
   by building the MPC on it;
3. ``tm_step`` and ``pm_step`` with the MPC on the identified model and on the thesis model
   (``thesis_ch6``), same seeds; the IAE of the stepped variable compared (target: identified
   within 20 % of the thesis model, ratio <= 1.2).

Dead times: every channel's fit reports what the ARX delay search found beside the thesis's
physical dead time; with ``delays='search'`` (``--delays search``) the runs' bags are
identified again with the found delays (``<run_dir>/ident_delay_search/``) and those fits
make the model file, so the chain finds its dead times from the data alone.

Every run checks itself (:mod:`tse_bringup.run_validity`); an invalid run is kept in the
result with its failed checks and never averaged in: a comparison with an invalid or
non-finite run meets no target, and the excitation runs' validity is reported.

``tse ident e2e`` (:func:`add_parser`) runs it and prints the table; ``tse ident e2e
--combine SPEED_RUN FEED_RUN --out model.yaml`` only combines two finished runs.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tse_mpc import model_file as mf

from .errors import DataError
from .model_export import build_model_spec
from .excitation_report import (DELAY_MODES, FEED_CHANNELS, SPEED_CHANNELS, ChannelFit,
                                identify_record, load_experiment, load_fits)

__all__ = [
    'CombineError',
    'EndToEndSettings',
    'ExcitationPlan',
    'MPC_CHANNELS',
    'PRIMARY_CV',
    'add_parser',
    'check_mpc_model',
    'combine_fits',
    'comparison_figure',
    'combine_runs',
    'format_table',
    'run_end_to_end',
]

#: The thesis's G = [[g11, g12], [0, g22]] in model-file order (inputs N, F; outputs T_m, P_m).
MPC_CHANNELS = ('tm_speed', 'tm_feed', 'pm_feed')
#: Closed-loop scenario -> the controlled variable whose IAE is compared.
PRIMARY_CV = {'tm_step': 'T_m', 'pm_step': 'P_m'}
THESIS_MODEL = 'thesis_ch6'


class CombineError(ValueError):
    """The fits do not make a 2x2 model the MPC accepts; the message says why."""


def check_mpc_model(spec: mf.ModelSpec, realisation: str = 'check') -> None:
    """Build the thesis MPC (default settings) on ``spec``; raise CombineError if it refuses.

    This is exactly what the ``mpc`` node does with its ``model_file`` and its
    ``realisation`` parameter (realisation test, prediction matrices, QP set-up).
    """
    from tse_mpc.mpc_core import MpcController

    try:
        MpcController(spec, minimal=realisation)
    except (ValueError, RuntimeError) as exc:
        raise CombineError(f'the MPC refuses model {spec.name!r}: {exc}') from None


def combine_fits(fits: Mapping[str, ChannelFit], *, name: str = 'identified',
                 ts: float = 1.0, description: str = '',
                 provenance: Mapping[str, Any] | None = None) -> mf.ModelSpec:
    """The 2x2 tse-model/1 spec of :data:`MPC_CHANNELS` from channel fits.

    The nominal point of a signal is the mean of its nominal values over the fits that use it
    (each run measures it in the minute before its excitation starts).

    Raises
    ------
    CombineError
        A channel is missing, or a fit was flagged not admissible for the MPC.
    """
    missing = [k for k in MPC_CHANNELS if k not in fits]
    if missing:
        raise CombineError(f'channel fit(s) {missing} missing (have {sorted(fits)}): the '
                           'speed run gives tm_speed, the feed run tm_feed and pm_feed')
    bad = [k for k in MPC_CHANNELS if not fits[k].admissible]
    if bad:
        raise CombineError(f'channel fit(s) {bad} are not admissible for the MPC: ' + '; '.join(
            f"{k}: {[r.get('reason') for r in fits[k].candidates]}" for k in bad))
    values: dict[str, list[float]] = {}
    for k in MPC_CHANNELS:
        f = fits[k]
        values.setdefault(f.recipe.input_name, []).append(f.input_nominal)
        values.setdefault(f.recipe.output_name, []).append(f.output_nominal)
    nominal = {s: sum(v) / len(v) for s, v in values.items()}
    entries = [fits[k].export_entry(nominal[fits[k].recipe.input_name],
                                    nominal[fits[k].recipe.output_name]) for k in MPC_CHANNELS]
    prov = {'combined_from': {k: str(fits[k].model.metadata.get('source', '')) for k in
                              MPC_CHANNELS},
            'structure': 'G = [[g11, g12], [0, g22]] (thesis eq. 6.9)'}
    prov.update(provenance or {})
    return build_model_spec(entries, name=name, ts=ts, description=description or (
        'ZSK-25 simulator, identified end to end: T_m/N^1.8 from the screw-speed RBS, T_m/F '
        'and P_m/F from the feed RBS (tse_ident.end_to_end)'), provenance=prov)


def combine_runs(run_dirs: Sequence[str | Path], out_path: str | Path, *,
                 name: str = 'identified', check: bool = True,
                 fits_dir: str = 'ident', realisation: str = 'check'
                 ) -> tuple[mf.ModelSpec, Path]:
    """Load the fits of excitation runs (``<run_dir>/<fits_dir>/*.json``), write the 2x2 file.

    Parameters
    ----------
    run_dirs : sequence of path
        Run directories of ``rbs_speed`` and ``rbs_feed`` (the ``seedN`` directories).
    out_path : path
        Model file to write.
    check : bool
        Build the MPC on the model first (:func:`check_mpc_model`).
    fits_dir : str
        ``ident`` (the scenario report's fits) or ``ident_delay_search``
        (:func:`refit_with_searched_delays`).
    realisation : {'check', 'reduce'}
        The MPC node's ``realisation`` the check builds with.

    Raises
    ------
    CombineError
        A channel is fitted in two runs, or missing, or the MPC refuses the model.
    DataError
        A run directory has no ``ident/`` fits.
    """
    fits: dict[str, ChannelFit] = {}
    for d in run_dirs:
        got = load_fits(Path(d) / fits_dir)
        if not got:
            raise DataError(f'{d}: no channel fits in {Path(d) / fits_dir} (is it an rbs_speed '
                            'or rbs_feed run?)')
        twice = sorted(set(got) & set(fits))
        if twice:
            raise CombineError(f'channel(s) {twice} fitted in two runs; give one speed run and '
                               'one feed run')
        fits.update(got)
    spec = combine_fits(fits, name=name, provenance={'runs': [str(d) for d in run_dirs]})
    if check:
        check_mpc_model(spec, realisation)
    return spec, mf.save_model_file(spec, out_path)


def refit_with_searched_delays(run_dir: str | Path) -> dict[str, ChannelFit]:
    """Identify an excitation run's bag again, every channel at its searched dead time.

    Reads ``<run_dir>/metrics.json`` for the bag and the channels (``rbs_speed`` or
    ``rbs_feed``), writes the fits to ``<run_dir>/ident_delay_search/`` (no Markdown reports)
    and returns them.

    Raises
    ------
    DataError
        Not an excitation run, or its bag cannot be read.
    """
    run_dir = Path(run_dir)
    try:
        summary = json.loads((run_dir / 'metrics.json').read_text())
        bag = Path(summary['bag'])
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(f'{run_dir}: no readable metrics.json with its bag: {exc}') from None
    if not bag.exists():              # a run directory moved since: its own bag
        bag = run_dir / bag.name
    channels = {'rbs_speed': SPEED_CHANNELS, 'rbs_feed': FEED_CHANNELS}.get(
        summary.get('scenario', ''))
    if channels is None:
        raise DataError(f'{run_dir}: scenario {summary.get("scenario")!r} is not rbs_speed or '
                        'rbs_feed')
    fits, _metrics, _figs = identify_record(
        load_experiment(bag), channels, run_dir / 'ident_delay_search',
        name=f'{summary["scenario"]}_delay_search', reports=False, delays='search')
    return fits


# ---------------------------------------------------------------------------------------------
# the whole chain on the node graph

@dataclass(frozen=True)
class ExcitationPlan:
    """One excitation scenario run.

    Attributes
    ----------
    scenario : str
        Shipped scenario name (``rbs_speed``, ``rbs_feed``) or a YAML path.
    duration_s : float or None
        Sim seconds (None: the scenario's).
    overrides : mapping
        Extra node parameters, e.g. ``{'excitation': {'design.n_values': 20}}``.
    """

    scenario: str
    duration_s: float | None = None
    overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ValueError(f'duration_s must be > 0, got {self.duration_s!r}')


@dataclass(frozen=True)
class EndToEndSettings:
    """What :func:`run_end_to_end` runs.

    Attributes
    ----------
    out_dir : Path
        Root of every run directory and of ``identified.yaml`` / ``e2e.json``.
    excitation_rtf : float
        Real-time factor of the excitation runs (1-200).
    closed_loop_rtf : float or None
        Real-time factor of the closed-loop runs (None: the scenario's, 50).
    seeds : tuple of int
        Plant noise seeds of the closed-loop runs (both models run every seed).
    excitation_seed : int
        Plant noise seed of the excitation runs.
    closed_loop : tuple of str
        Closed-loop scenarios (keys of :data:`PRIMARY_CV`); empty: identification only.
    speed, feed : ExcitationPlan
    reference_model : str
        Model file of the reference MPC (``thesis_ch6``).
    reuse_runs : (Path, Path) or None
        Finished ``rbs_speed`` and ``rbs_feed`` run directories to take the fits from
        instead of running the excitation again.
    closed_loop_attempts : int
        Tries per closed-loop run (a run the graph aborts, e.g. an enable refused because
        a starved node saw stale measurements, is repeated; the failures are kept).
    delays : {'physics', 'search'}
        Dead times of the model file's channels: the thesis's, or the ARX delay search's
        (:func:`refit_with_searched_delays`). Both are reported either way.
    """

    out_dir: Path
    excitation_rtf: float = 100.0
    closed_loop_rtf: float | None = None
    seeds: tuple[int, ...] = (0,)
    excitation_seed: int = 0
    closed_loop: tuple[str, ...] = ('tm_step', 'pm_step')
    speed: ExcitationPlan = ExcitationPlan('rbs_speed')
    feed: ExcitationPlan = ExcitationPlan('rbs_feed')
    reference_model: str = THESIS_MODEL
    reuse_runs: tuple[Path, Path] | None = None
    closed_loop_attempts: int = 2
    delays: str = 'physics'

    def __post_init__(self) -> None:
        if self.delays not in DELAY_MODES:
            raise ValueError(f'delays must be one of {DELAY_MODES}, got {self.delays!r}')
        if self.closed_loop_attempts < 1:
            raise ValueError(f'closed_loop_attempts must be >= 1, got '
                             f'{self.closed_loop_attempts}')
        object.__setattr__(self, 'out_dir', Path(self.out_dir))
        if self.reuse_runs is not None:
            if len(self.reuse_runs) != 2:
                raise ValueError('reuse_runs must be (speed run dir, feed run dir)')
            object.__setattr__(self, 'reuse_runs', tuple(Path(p) for p in self.reuse_runs))
        for name in ('excitation_rtf', 'closed_loop_rtf'):
            v = getattr(self, name)
            if v is not None and not 1.0 <= v <= 200.0:
                raise ValueError(f'{name} must be in [1, 200], got {v!r}')
        if not self.seeds and self.closed_loop:
            raise ValueError('seeds must not be empty when closed_loop scenarios are run')
        unknown = [s for s in self.closed_loop if s not in PRIMARY_CV]
        if unknown:
            raise ValueError(f'closed_loop: unknown scenario(s) {unknown}; use '
                             f'{sorted(PRIMARY_CV)}')


def _say(msg: str, stream=sys.stderr) -> None:
    stream.write(f'[e2e] {msg}\n')
    stream.flush()


def _run(scenario_ref: str, run_dir: Path, *, domain_id: int, seed: int, rtf: float | None,
         duration_s: float | None, overrides: Mapping[str, Mapping[str, Any]],
         controller: str | None = None, progress: bool = False):
    from tse_bringup.scenario import Scenario
    from tse_bringup.scenario_runner import run_scenario

    sc = Scenario.load(scenario_ref, controller=controller)
    if rtf is not None:
        sc = dataclasses.replace(sc, real_time_factor=float(rtf))
    if duration_s is not None:
        sc = dataclasses.replace(sc, duration_s=float(duration_s))
    t0 = time.monotonic()
    run = run_scenario(sc, run_dir, domain_id=domain_id, seed=seed, progress=progress,
                       extra_overrides={k: dict(v) for k, v in overrides.items()})
    return run, time.monotonic() - t0


def run_end_to_end(settings: EndToEndSettings, *, domain_id: int | None = None,
                   progress: bool = False) -> dict[str, Any]:
    """Run the whole chain (module docstring); return the results and write ``e2e.json``.

    Returns
    -------
    dict
        ``excitation``: per run (``speed``, ``feed``) its metrics, run directory, sim and wall
        times; ``model_file``; ``gains``: per channel identified vs thesis gain and fits;
        ``closed_loop``: per scenario and model the per-seed IAE of T_m and P_m, run validity
        and wall times; ``comparison``: per scenario the mean IAE of its stepped variable for
        both models over the valid runs and their ratio (identified / thesis); ``delays``:
        per channel the thesis's and the searched dead time and which one the model file
        took.
    """
    from tse_bringup.testing.ros_processes import claim_domain_id

    out = settings.out_dir
    out.mkdir(parents=True, exist_ok=True)
    lease = None
    if domain_id is None:
        lease = claim_domain_id(1, 101)
        domain_id = lease.domain_id
    result: dict[str, Any] = {'settings': {
        'excitation_rtf': settings.excitation_rtf, 'closed_loop_rtf': settings.closed_loop_rtf,
        'seeds': list(settings.seeds), 'excitation_seed': settings.excitation_seed,
        'closed_loop': list(settings.closed_loop), 'reference_model': settings.reference_model,
        'delays': settings.delays}}
    try:
        run_dirs = {}
        for i, (key, plan) in enumerate((('speed', settings.speed), ('feed', settings.feed))):
            if settings.reuse_runs is not None:
                rd = settings.reuse_runs[i]
                summary = json.loads((rd / 'metrics.json').read_text())
                entry = {'scenario': summary['scenario'], 'run_dir': str(rd), 'reused': True,
                         'sim_time_s': summary['sim_time_s'],
                         'wall_time_s': summary['wall_time_s'], 'total_wall_s': float('nan'),
                         'metrics': summary['metrics'], 'valid': summary.get('valid'),
                         'failed_checks': summary.get('failed_checks', [])}
            else:
                _say(f'excitation {plan.scenario} at x{settings.excitation_rtf:g}')
                run, wall = _run(plan.scenario, out / plan.scenario, domain_id=domain_id,
                                 seed=settings.excitation_seed, rtf=settings.excitation_rtf,
                                 duration_s=plan.duration_s, overrides=plan.overrides,
                                 progress=progress)
                rd = Path(run.run_dir)
                entry = {'scenario': run.scenario.name, 'run_dir': str(rd),
                         'sim_time_s': run.sim_time_s, 'wall_time_s': run.wall_time_s,
                         'total_wall_s': wall, 'metrics': run.metrics, 'valid': run.valid,
                         'failed_checks': run.failed_checks}
                if not run.valid:
                    failed = [k for k, c in run.run_checks.items() if c.get('passed') is False]
                    _say(f'  {plan.scenario} is INVALID by its run checks {failed}: its fits '
                         'are kept, but the model rests on a damaged record')
                _say(f'  {run.sim_time_s:.0f} s sim in {run.wall_time_s:.1f} s wall '
                     f'(x{run.sim_time_s / max(run.wall_time_s, 1e-9):.1f}), {wall:.1f} s '
                     'total')
            run_dirs[key] = rd
            result.setdefault('excitation', {})[key] = entry
        t0 = time.monotonic()
        physics = {**load_fits(run_dirs['speed'] / 'ident'),
                   **load_fits(run_dirs['feed'] / 'ident')}
        fits_dir = 'ident'
        if settings.delays == 'search':
            _say('identifying both records again at the searched dead times')
            for rd in run_dirs.values():
                refit_with_searched_delays(rd)
            fits_dir = 'ident_delay_search'
        realisation = 'check'
        try:
            spec, model_path = combine_runs([run_dirs['speed'], run_dirs['feed']],
                                            out / 'identified.yaml', fits_dir=fits_dir)
        except CombineError as exc:
            # delays on both channels of one output can leave the assembled realisation
            # non-minimal: the MPC node then needs realisation:=reduce, and the report says so
            if settings.delays != 'search' or 'not minimal' not in str(exc):
                raise
            _say(f'{exc}: building with realisation reduce')
            realisation = 'reduce'
            result['realisation_refused'] = str(exc)
            spec, model_path = combine_runs([run_dirs['speed'], run_dirs['feed']],
                                            out / 'identified.yaml', fits_dir=fits_dir,
                                            realisation=realisation)
        result['realisation'] = realisation
        result['model_file'] = str(model_path)
        result['combine_wall_s'] = time.monotonic() - t0
        fits = {**load_fits(run_dirs['speed'] / fits_dir),
                **load_fits(run_dirs['feed'] / fits_dir)}
        result['gains'] = {k: {**f.summary(), 'in_mpc': f.recipe.in_mpc,
                               'thesis_case': f.recipe.thesis_case}
                           for k, f in fits.items()}
        result['delays'] = delay_table(physics, fits, settings.delays)
        _say(f'model file {model_path}')
        result['closed_loop'] = {}
        models = {'thesis': {'model_file': settings.reference_model},
                  'identified': {'model_file': str(model_path), 'realisation': realisation}}
        for scen in settings.closed_loop:
            per_model: dict[str, list[dict[str, Any]]] = {}
            for label, ref in models.items():
                for seed in settings.seeds:
                    errors = []
                    for attempt in range(1, settings.closed_loop_attempts + 1):
                        rd = out / scen / f'{label}-seed{seed}' / f'attempt{attempt}'
                        try:
                            run, wall = _run(scen, rd, domain_id=domain_id, seed=seed,
                                             rtf=settings.closed_loop_rtf, duration_s=None,
                                             overrides={'mpc': ref},
                                             controller='mpc', progress=progress)
                            break
                        except RuntimeError as exc:   # e.g. the enable refused: node starved
                            errors.append(f'attempt {attempt}: {exc}')
                            _say(f'{scen} {label} seed {seed}: {exc}')
                    else:
                        raise RuntimeError(f'{scen} with the {label} model, seed {seed}, failed '
                                           f'{settings.closed_loop_attempts} times: {errors}')
                    cv = run.metrics.get('cv', {})
                    row = {'seed': seed, 'run_dir': str(rd), 'failed_attempts': errors,
                           'valid': run.valid, 'failed_checks': run.failed_checks,
                           'iae': {k: cv.get(k, {}).get('iae') for k in ('T_m', 'P_m')},
                           'targets_met': run.metrics.get('targets_met', {}),
                           'violations_total': run.metrics.get('violations_total'),
                           'sim_time_s': run.sim_time_s, 'wall_time_s': run.wall_time_s,
                           'total_wall_s': wall}
                    per_model.setdefault(label, []).append(row)
                    _say(f'{scen} {label} seed {seed}: IAE T_m {row["iae"]["T_m"]:.2f} degC*s, '
                         f'P_m {row["iae"]["P_m"]:.1f} psi*s ({wall:.1f} s wall)')
            result['closed_loop'][scen] = per_model
        result['comparison'] = _comparison(result['closed_loop'])
    finally:
        if lease is not None:
            lease.release()
    (out / 'e2e.json').write_text(json.dumps(result, indent=1, default=float))
    return result


def delay_table(physics: Mapping[str, ChannelFit], used: Mapping[str, ChannelFit],
                mode: str) -> dict[str, dict[str, Any]]:
    """Per channel: the thesis's dead time, the searched one, the model file's (s)."""
    out = {}
    for key, f in physics.items():
        d = f.model.metadata.get('delay_search') or {}
        out[key] = {'thesis_s': d.get('dead_time_physics_s'),
                    'found_s': d.get('dead_time_found_s'), 'search_ts': d.get('ts'),
                    'difference_s': d.get('difference_s'), 'error': d.get('error', ''),
                    'model_s': used[key].dead_time_s if key in used else None,
                    'mode': mode}
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _mean(values: Sequence[float]) -> float:
    """Mean of ``values``; NaN when any is missing or non-finite (a run that never got a
    number is a failure, not a run to leave out)."""
    if not values or not all(_is_number(v) for v in values):
        return float('nan')
    return sum(values) / len(values)


def _comparison(closed_loop: Mapping[str, Mapping[str, list[dict[str, Any]]]]
                ) -> dict[str, Any]:
    """Per scenario: mean IAE of both models over their valid runs, the ratio, and whether
    the target (ratio <= 1.2) is met, which needs every run valid with a finite IAE."""
    out = {}
    for scen, per_model in closed_loop.items():
        cv = PRIMARY_CV[scen]
        other = 'P_m' if cv == 'T_m' else 'T_m'
        valid = {m: [r for r in rows if r.get('valid', True) is not False]
                 for m, rows in per_model.items()}
        iae = {m: _mean([r['iae'][cv] for r in rows]) for m, rows in valid.items()}
        iae_other = {m: _mean([r['iae'][other] for r in rows]) for m, rows in valid.items()}
        ratio = (iae['identified'] / iae['thesis'] if _is_number(iae['thesis'])
                 and iae['thesis'] and _is_number(iae['identified']) else float('nan'))
        n_invalid = sum(len(per_model[m]) - len(valid[m]) for m in per_model)
        out[scen] = {'cv': cv, 'iae_thesis': iae['thesis'],
                     'iae_identified': iae['identified'], 'ratio': ratio,
                     'target_met': bool(n_invalid == 0 and _is_number(ratio) and ratio <= 1.2),
                     'runs': {m: len(rows) for m, rows in per_model.items()},
                     'invalid_runs': n_invalid,
                     f'iae_{other}_thesis': iae_other['thesis'],
                     f'iae_{other}_identified': iae_other['identified']}
    return out


def format_table(result: Mapping[str, Any]) -> str:
    """Plain-text tables of a :func:`run_end_to_end` result (numbers as measured)."""
    lines = ['Identification (estimation: first half; fit % eq. 4.8 on the whole record / '
             'on the second half)', '',
             f'{"channel":<10}{"model":<22}{"fit %":>7}{"2nd half":>9}{"thesis fit":>11}'
             f'{"gain":>12}{"thesis gain":>13}{"ratio":>7}  in G']
    for k, g in result.get('gains', {}).items():
        lines.append(f'{k:<10}{g["model"]:<22}{g["fit_percent"]:>7.1f}'
                     f'{g["fit_validation_percent"]:>9.1f}{g["thesis_fit_percent"]:>11.0f}'
                     f'{g["gain"]:>12.4g}{g["thesis_gain"]:>13.4g}{g["gain_ratio"]:>7.3f}  '
                     f'{"yes" if g["in_mpc"] else "no"}')
    if result.get('delays'):
        mode = next(iter(result['delays'].values()))['mode']
        lines += ['', f'Dead times (s; ARX delay search on the estimation half; the model file '
                  f'takes the {"searched" if mode == "search" else "thesis"} ones)', '',
                  f'{"channel":<10}{"thesis":>8}{"found":>8}{"found-thesis":>14}{"model":>8}']
        for k, d in result['delays'].items():
            if d.get('error'):
                lines.append(f'{k:<10}{d["thesis_s"]!s:>8}  search failed: {d["error"]}')
                continue
            lines.append(f'{k:<10}{d["thesis_s"]:>8.0f}{d["found_s"]:>8.0f}'
                         f'{d["difference_s"]:>+14.0f}{d["model_s"]:>8.0f}')
    if result.get('realisation') == 'reduce':
        lines += ['', 'The MPC refused the searched-delay model with realisation check '
                  f'({result.get("realisation_refused", "")}); it runs with realisation reduce.']
    invalid = [f'{e["scenario"]}' for e in result.get('excitation', {}).values()
               if e.get('valid') is False]
    if invalid:
        lines += ['', f'INVALID excitation run(s) by their run checks: {invalid}']
    lines += ['', 'Wall times', '']
    for key, e in result.get('excitation', {}).items():
        lines.append(f'  {e["scenario"]:<12} {e["sim_time_s"]:7.0f} s sim in '
                     f'{e["wall_time_s"]:6.1f} s wall (x{e["sim_time_s"] / e["wall_time_s"]:.1f})'
                     + (' (reused run)' if e.get('reused') else
                        f', {e["total_wall_s"]:.1f} s with start-up and report'))
    for scen, per_model in result.get('closed_loop', {}).items():
        for m, rows in per_model.items():
            w = [r['total_wall_s'] for r in rows]
            lines.append(f'  {scen:<8} {m:<10} {len(rows)} run(s), {sum(w):.1f} s wall')
    if result.get('comparison'):
        lines += ['', 'Closed loop, MPC on the identified vs the thesis model (same seeds; IAE '
                  'over the run from the enable)', '',
                  f'{"scenario":<10}{"CV":<5}{"IAE thesis":>12}{"IAE ident.":>12}{"ratio":>8}'
                  f'  target <= 1.2   other CV IAE thesis / ident.']
        for scen, c in result['comparison'].items():
            other = 'P_m' if c['cv'] == 'T_m' else 'T_m'
            if c.get('invalid_runs'):
                lines.append(f'{scen:<10}{c["invalid_runs"]} INVALID run(s) left out of the '
                             'means: target not met')
            lines.append(f'{scen:<10}{c["cv"]:<5}{c["iae_thesis"]:>12.2f}'
                         f'{c["iae_identified"]:>12.2f}{c["ratio"]:>8.3f}  '
                         f'{"met" if c["target_met"] else "NOT met":<15}'
                         f'{other} {c[f"iae_{other}_thesis"]:.1f} / '
                         f'{c[f"iae_{other}_identified"]:.1f}')
    return '\n'.join(lines)


def comparison_figure(result: Mapping[str, Any], path: str | Path, *,
                      namespace: str = '/tse', smooth_s: float = 10.0) -> Path:
    """Closed-loop responses, MPC on the identified vs the thesis model (first seed).

    One column per scenario: its stepped variable (raw, thin; ``smooth_s`` moving average,
    bold) and the two commands.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    from tse_bringup.bag_reader import read_bag_series

    topics = {'T_m': 'die/melt_temperature', 'P_m': 'die/melt_pressure',
              'N': 'drive/screw_speed/command', 'F': 'feeder/feed_rate/command'}
    units = {'T_m': 'degC', 'P_m': 'psi', 'N': 'rpm', 'F': 'kg/h'}
    scens = list(result.get('closed_loop', {}))
    if not scens:
        raise ValueError('result has no closed-loop runs to plot')
    fig, axes = plt.subplots(3, len(scens), figsize=(6.5 * len(scens), 7.5), sharex='col',
                             squeeze=False)
    colours = {'thesis': 'k', 'identified': 'r'}
    for j, scen in enumerate(scens):
        cv = PRIMARY_CV[scen]
        for label, rows in result['closed_loop'][scen].items():
            bag = Path(rows[0]['run_dir']) / 'bag'
            raw = read_bag_series(bag, [f"{namespace}/{topics[k]}" for k in (cv, 'N', 'F')])
            t0 = min(v[0][0] for v in raw.values() if len(v[0]))
            c = colours.get(label, 'b')
            for i, key in enumerate((cv, 'N', 'F')):
                t_ns, y = raw[f'{namespace}/{topics[key]}']
                t = (np.asarray(t_ns) - t0) * 1e-9
                ax = axes[i, j]
                if i == 0:
                    n = max(1, int(round(smooth_s / max(np.median(np.diff(t)), 1e-3))))
                    ys = np.convolve(y, np.ones(n) / n, mode='same')
                    ax.plot(t, y, color=c, lw=0.3, alpha=0.25, zorder=1)
                    iae = rows[0]['iae'][cv]
                    ax.plot(t[n:-n], ys[n:-n], color=c, lw=1.4, zorder=3,
                            label=f'{label} model: IAE {iae:.1f} {units[cv]}*s '
                            f'({smooth_s:g} s mean)')
                else:
                    ax.step(t, y, where='post', color=c, lw=1.0, label=f'{label} model')
                ax.set_ylabel(f'{key} ({units[key]})' + (' command' if i else ''), fontsize=8)
        comp = result.get('comparison', {}).get(scen, {})
        n_seeds = len(result['closed_loop'][scen]['thesis'])
        axes[0, j].set_title(f"{scen}: MPC on identified vs thesis model (seed "
                             f"{result['closed_loop'][scen]['thesis'][0]['seed']}); IAE ratio "
                             f"of the means over {n_seeds} seed(s) "
                             f"{comp.get('ratio', float('nan')):.3f}", fontsize=9)
        axes[0, j].legend(fontsize=7, loc='lower right')
        axes[1, j].legend(fontsize=7, loc='best')
        axes[2, j].set_xlabel('sim time (s)')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


# ---------------------------------------------------------------------------------------------
# command line: ``tse ident e2e``

def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``e2e`` to the ``tse-ident`` / ``tse ident`` subcommands."""
    p = subparsers.add_parser(
        'e2e', help='end to end on the node graph: RBS runs, fit, 2x2 model, MPC scenarios',
        description='Run rbs_speed and rbs_feed on the full node graph, identify, write one '
        '2x2 model file, then tm_step and pm_step with the MPC on the identified and on the '
        'thesis model; print the tables. With --combine only combine two finished runs.')
    p.add_argument('--out', type=Path, default=None,
                   help='root directory (default ./runs/e2e-<time>); with --combine: the '
                   'model file')
    p.add_argument('--rtf', type=float, default=100.0, help='excitation real-time factor')
    p.add_argument('--closed-loop-rtf', type=float, default=20.0,
                   help='closed-loop real-time factor (default 20: at the scenarios\' 50 a '
                   'loaded 2-core machine starves the MPC node, which then dominates the IAE)')
    p.add_argument('--seeds', type=int, default=1, help='closed-loop seeds 0..N-1')
    p.add_argument('--excitation-seed', type=int, default=0, help='plant seed of the RBS runs')
    p.add_argument('--no-closed-loop', action='store_true', help='identification only')
    p.add_argument('--delays', choices=DELAY_MODES, default='physics',
                   help='dead times of the model file: the thesis\'s (physics, default) or '
                   'the ARX delay search\'s (search); both are printed either way')
    p.add_argument('--combine', nargs=2, metavar=('SPEED_RUN', 'FEED_RUN'), default=None,
                   help='combine the fits of two finished runs into --out')
    p.add_argument('--domain-id', type=int, default=None)
    p.add_argument('--json', action='store_true', help='print the result as JSON')
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    try:
        if args.combine:
            out = args.out or Path('identified.yaml')
            spec, path = combine_runs(args.combine, out)
            print(f'{path}: {spec.name}, channels '
                  f'{[c.label for c in spec.channels]}', file=sys.stderr)
            return 0
        root = args.out or Path('runs') / f"e2e-{time.strftime('%Y%m%d-%H%M%S')}"
        settings = EndToEndSettings(
            out_dir=root, excitation_rtf=args.rtf, closed_loop_rtf=args.closed_loop_rtf,
            seeds=tuple(range(args.seeds)), excitation_seed=args.excitation_seed,
            closed_loop=() if args.no_closed_loop else ('tm_step', 'pm_step'),
            delays=args.delays)
        result = run_end_to_end(settings, domain_id=args.domain_id, progress=not args.json)
    except (ValueError, RuntimeError, OSError) as exc:
        print(f'tse ident e2e: error: {exc}', file=sys.stderr)
        return 2
    print(json.dumps(result, indent=1, default=float) if args.json else format_table(result))
    return 0


"""The blend experiment's analysis: one function for ``tse-ident correlate`` and the scenario.

:func:`correlation_report` reads the lab results and the process outputs of one or more
bags, forms the per-container statistics, runs the log-log correlation of thesis sec.
4.4-4.6 (:mod:`tse_ident.quality_correlation`) and writes ``correlation.json``,
``correlation.md`` and the Fig. 4.3/4.4 figures.  :func:`blend_experiment_report` is the
``report`` of the ``blend_experiment`` scenario: the same analysis on the run's bag, into
``<run>/correlation/``, and the metrics say whether the selection of the thesis (P_m die,
T_m die and T_m A ranked above torque and P_m at A/B) was reproduced.
"""
from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .lab_records import LabRecords, read_lab_results, read_outputs
from .quality_correlation import (BLEND_CHANNEL, DEFAULT_BLEND_STEP, DEFAULT_CHANNELS,
                                  DEFAULT_CONFIDENCE, DEFAULT_MIN_SAMPLES, DEFAULT_R2_MIN,
                                  DEFAULT_SNR_MIN, CorrelationResult, SampleTable, correlate, window_samples)
from .quality_figures import write_figures

__all__ = ['CorrelationReport', 'THESIS_SELECTION', 'THESIS_REJECTED', 'blend_experiment_report',
           'correlation_report', 'selection_reproduced']

#: The outputs the thesis selected (sec. 4.6.1) and those it found unusable.
THESIS_SELECTION = ('die/melt_pressure', 'die/melt_temperature', 'zone_a/melt_temperature')
THESIS_REJECTED = ('drive/torque', 'zone_a/melt_pressure', 'zone_b/melt_pressure')


@dataclass(frozen=True)
class CorrelationReport:
    """What :func:`correlation_report` computed and wrote."""

    result: CorrelationResult
    lab: LabRecords
    table: SampleTable
    out: Path
    figures: dict[str, Path]
    document: dict[str, Any]


def correlation_report(bags: Sequence[str | Path], out: Path, *, namespace: str | None = None,
                       channels: Sequence[str] = DEFAULT_CHANNELS,
                       blend_channel: str | None = BLEND_CHANNEL,
                       r2_min: float = DEFAULT_R2_MIN, confidence: float = DEFAULT_CONFIDENCE,
                       snr_min: float = DEFAULT_SNR_MIN,
                       min_samples: int = DEFAULT_MIN_SAMPLES,
                       blend_step: float = DEFAULT_BLEND_STEP) -> CorrelationReport:
    """Correlate the lab results of ``bags`` with ``channels``; write the files into ``out``.

    Raises
    ------
    DataError, ValueError
        No lab results, too few usable windows, unreadable bags (the message says which).
    """
    bags = [str(Path(b)) for b in bags]
    lab = read_lab_results(bags, namespace=namespace)
    sources = [read_outputs(b, channels, lab.namespace,
                            optional=[blend_channel] if blend_channel else []) for b in bags]
    home = [bags.index(r.bag) for r in lab.records]
    table = window_samples(lab.results, sources, channels=channels, home=home,
                           blend_channel=blend_channel, min_samples=min_samples,
                           blend_step=blend_step)
    res = correlate(table, r2_min=r2_min, confidence=confidence, snr_min=snr_min)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = write_figures(res, out)
    doc = res.to_dict()
    doc['lab'] = {'namespace': lab.namespace, 'bags': bags, 'topics': dict(lab.topics),
                  'n_results': len(lab.records), 'skipped_counts': lab.skip_counts,
                  'skipped': [s.to_dict() for s in lab.skipped]}
    doc['settings'] = {'channels': list(channels), 'blend_channel': blend_channel,
                       'r2_min': r2_min, 'confidence': confidence, 'snr_min': snr_min,
                       'min_samples': min_samples, 'blend_step': blend_step}
    doc['figures'] = {k: p.name for k, p in figures.items()}
    (out / 'correlation.json').write_text(json.dumps(doc, indent=1, allow_nan=False) + '\n',
                                          encoding='utf-8')
    (out / 'correlation.md').write_text(res.to_markdown(), encoding='utf-8')
    return CorrelationReport(res, lab, table, out, figures, doc)


def selection_reproduced(ranking: Sequence[str], candidates: Sequence[str]) -> bool:
    """True when every output of :data:`THESIS_SELECTION` is a candidate and ranks above
    every output of :data:`THESIS_REJECTED` (none of which is a candidate)."""
    pos = {ch: i for i, ch in enumerate(ranking)}
    if any(ch not in pos for ch in THESIS_SELECTION + THESIS_REJECTED):
        return False
    return (all(ch in candidates for ch in THESIS_SELECTION)
            and not any(ch in candidates for ch in THESIS_REJECTED)
            and max(pos[c] for c in THESIS_SELECTION) < min(pos[c] for c in THESIS_REJECTED))


def blend_experiment_report(run: Any) -> dict[str, Any]:
    """Scenario report: the correlation of the run's bag, and whether it picks the thesis's
    controlled variables."""
    rep = correlation_report([run.bag_path], Path(run.run_dir) / 'correlation')
    run.figures.extend(rep.figures.values())
    res = rep.result
    reproduced = selection_reproduced(res.ranking, res.candidates)
    fitted = [o for o in res.outputs if o.mi_fit is not None]
    return {'n_lab_results': len(rep.lab.records),
            'r2_vs_melt_index': {o.channel: o.mi_fit.r2 for o in fitted},
            'change_to_noise': {o.channel: o.change_to_noise for o in fitted},
            'ranking': list(res.ranking),
            'candidates': list(res.candidates), 'recommendation': res.recommendation(),
            'outputs': rep.document.get('outputs'),
            'targets_met': {'thesis_selection_reproduced': reproduced}}

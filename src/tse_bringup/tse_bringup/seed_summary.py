"""Summary of a scenario over several seeds: every seed counted, the failed ones too.

A seed whose run failed (a node died, the bag lacks a topic, the report raised) stays in the
summary with its error: it counts as *not met* for every target, it is listed under
``failed_seeds``, and the aggregate statistics say over how many seeds they were taken. A
failed seed is never dropped, so "3/3 met" always means three runs that ran and met.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from tse_bringup.results_page import ResultsPage

__all__ = ['SeedOutcome', 'aggregate_metrics', 'summarise', 'results_page', 'flatten_metrics']


@dataclass
class SeedOutcome:
    """One seed's run: its metrics, or the error that ended it."""

    seed: int
    metrics: dict[str, Any] | None = None
    error: str | None = None
    run_dir: str = ''
    bag: str = ''
    figures: list[str] = field(default_factory=list)
    wall_time_s: float = float('nan')

    @property
    def ok(self) -> bool:
        return self.error is None and self.metrics is not None

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {'seed': self.seed, 'run_dir': self.run_dir, 'bag': self.bag,
                             'figures': self.figures,
                             'wall_time_s': round(self.wall_time_s, 1)}
        if self.ok:
            d['metrics'] = self.metrics
        else:
            d['error'] = self.error
        return d


def flatten_metrics(d: dict[str, Any], prefix: str = '') -> dict[str, float]:
    """Nested metrics -> ``{'cv.T_m.iae': 147.2, ...}`` (numbers only, booleans left out)."""
    out: dict[str, float] = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(flatten_metrics(v, key + '.'))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[key] = float(v)
    return out


def aggregate_metrics(per_seed: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean, sample standard deviation, min, max and count over seeds of each numeric metric.

    Non-finite values (a settling time that never came is ``inf``) are left out of the
    statistics; ``n`` says over how many seeds each one was taken.
    """
    flat = [flatten_metrics(m) for m in per_seed]
    keys = sorted(set().union(*flat)) if flat else []
    out = {}
    for k in keys:
        vals = [f[k] for f in flat if k in f and math.isfinite(f[k])]
        if not vals:
            continue
        mean = sum(vals) / len(vals)
        var = sum((v - mean) ** 2 for v in vals) / (len(vals) - 1) if len(vals) > 1 else 0.0
        out[k] = {'mean': mean, 'std': math.sqrt(var), 'min': min(vals), 'max': max(vals),
                  'n': len(vals)}
    return out


def _targets(outcomes: list[SeedOutcome]) -> dict[str, dict[str, int]]:
    """Target -> seeds that met it, of all seeds (a failed seed meets none)."""
    met = [o.metrics.get('targets_met', {}) if o.ok else {} for o in outcomes]
    names = dict.fromkeys(k for m in met for k in m)
    return {k: {'met': sum(1 for m in met if m.get(k)), 'of': len(outcomes)} for k in names}


def summarise(scenario: str, controller: str | None,
              outcomes: list[SeedOutcome]) -> dict[str, Any]:
    """The ``summary.json`` of a multi-seed run (see module docstring)."""
    good = [o.metrics for o in outcomes if o.ok]
    out: dict[str, Any] = {'scenario': scenario, 'controller': controller,
                           'seeds': [o.seed for o in outcomes],
                           'failed_seeds': [o.seed for o in outcomes if not o.ok],
                           'runs': [o.as_dict() for o in outcomes],
                           'targets': _targets(outcomes)}
    if len(outcomes) > 1:
        out['aggregate'] = aggregate_metrics(good)
    return out


def results_page(summary: dict[str, Any], command: list[str] | str | None = None,
                 skip_prefixes: tuple[str, ...] = ('evaluated_',)) -> ResultsPage:
    """A results page of ``summary``: per-seed metrics with mean and range, targets k of n."""
    name = f"scenario_{summary['scenario']}_{summary['controller'] or 'run'}"
    page = ResultsPage(name, f"Scenario `{summary['scenario']}` with "
                       f"`{summary['controller'] or 'its graph'}`", command=command)
    runs = summary['runs']
    failed = summary['failed_seeds']
    page.text(f"Seeds {', '.join(str(s) for s in summary['seeds'])}; "
              + (f"**failed: {', '.join(str(s) for s in failed)}** (counted as not met)."
                 if failed else 'every seed ran to the end.'))
    if summary['targets']:
        page.table(['target', 'met'], [[k, f"{v['met']} of {v['of']}"]
                                       for k, v in summary['targets'].items()])
    flat = {r['seed']: flatten_metrics(r['metrics']) for r in runs if 'metrics' in r}
    keys = sorted({k for f in flat.values() for k in f
                   if not k.startswith(skip_prefixes) and not k.startswith('targets_met')})
    agg = summary.get('aggregate', {})
    header = ['metric', *(f'seed {s}' for s in flat)]
    if agg:
        header += ['mean', 'min – max']
    rows = []
    for k in keys:
        row: list[Any] = [k, *(f.get(k) for f in flat.values())]
        if agg:
            a = agg.get(k)
            row += ([a['mean'], f"{a['min']:.4g} – {a['max']:.4g}"] if a else [None, None])
        rows.append(row)
    if rows:
        page.table(header, rows)
    for r in runs:
        if 'error' in r:
            page.text(f"Seed {r['seed']} failed: `{r['error']}` (run directory "
                      f"`{r['run_dir']}`).")
    return page

"""Summary of a scenario over several seeds: every seed counted, the failed ones too.

A seed whose run failed (a node died, the bag lacks a topic, the report raised) stays in the
summary with its error: it counts as *not met* for every target, it is listed under
``failed_seeds``, and the aggregate statistics say over how many seeds they were taken. A
failed seed is never dropped, so "3/3 met" always means three runs that ran and met.

A seed that ran but failed its run checks (:mod:`tse_bringup.run_validity`: steps missing,
measurements lost or late, the bag ending early) is *invalid*: listed under
``invalid_seeds`` with its failed checks, counted as not met for every target, and never
averaged into the aggregate statistics; its metrics still show in the per-seed table.

A metric that is not finite (a settling time that never came is ``inf``) is not dropped
either: it shows in the per-seed table and ``per_seed``, the aggregate says how many seeds had
it (``non_finite``) beside the statistics of the finite ones, and the target it belongs to is
not met by that seed (the report's check compares it with the limit).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from tse_bringup.results_page import ResultsPage, format_number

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
    valid: bool = True
    failed_checks: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """The run ran to the end and its report gave metrics."""
        return self.error is None and self.metrics is not None

    @property
    def counted(self) -> bool:
        """Ran and passed its run checks: its metrics are a result."""
        return self.ok and self.valid

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {'seed': self.seed, 'run_dir': self.run_dir, 'bag': self.bag,
                             'figures': self.figures,
                             'wall_time_s': round(self.wall_time_s, 1)}
        if self.ok:
            d['valid'] = bool(self.valid)
            if not self.valid:
                d['failed_checks'] = self.failed_checks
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
    statistics; ``n`` says over how many seeds each one was taken and ``non_finite`` (present
    when not 0) how many seeds had a non-finite value. A metric no seed had finite keeps its
    entry (``n`` 0, no statistics): it is never silently dropped.
    """
    flat = [flatten_metrics(m) for m in per_seed]
    keys = sorted(set().union(*flat)) if flat else []
    out: dict[str, dict[str, float]] = {}
    for k in keys:
        vals = [f[k] for f in flat if k in f and math.isfinite(f[k])]
        bad = sum(1 for f in flat if k in f and not math.isfinite(f[k]))
        if not vals:
            out[k] = {'n': 0, 'non_finite': bad}
            continue
        mean = sum(vals) / len(vals)
        var = sum((v - mean) ** 2 for v in vals) / (len(vals) - 1) if len(vals) > 1 else 0.0
        out[k] = {'mean': mean, 'std': math.sqrt(var), 'min': min(vals), 'max': max(vals),
                  'n': len(vals)}
        if bad:
            out[k]['non_finite'] = bad
    return out


def _targets(outcomes: list[SeedOutcome]) -> dict[str, dict[str, int]]:
    """Target -> seeds that met it, of all seeds (a failed or invalid seed meets none)."""
    met = [o.metrics.get('targets_met', {}) if o.counted else {} for o in outcomes]
    # a target that only an invalid seed reported is listed all the same (met by none)
    names = dict.fromkeys(k for o in outcomes if o.ok for k in o.metrics.get('targets_met', {}))
    return {k: {'met': sum(1 for m in met if m.get(k)), 'of': len(outcomes)} for k in names}


def _per_seed(outcomes: list[SeedOutcome]) -> dict[str, dict[str, float]]:
    """Metric -> seed -> value of every seed that ran (invalid ones too, ``inf`` kept)."""
    out: dict[str, dict[str, float]] = {}
    for o in outcomes:
        if o.ok:
            for k, v in flatten_metrics(o.metrics).items():
                out.setdefault(k, {})[str(o.seed)] = v
    return out


def summarise(scenario: str, controller: str | None,
              outcomes: list[SeedOutcome]) -> dict[str, Any]:
    """The ``summary.json`` of a multi-seed run (see module docstring)."""
    good = [o.metrics for o in outcomes if o.counted]
    out: dict[str, Any] = {'scenario': scenario, 'controller': controller,
                           'seeds': [o.seed for o in outcomes],
                           'failed_seeds': [o.seed for o in outcomes if not o.ok],
                           'invalid_seeds': [o.seed for o in outcomes if o.ok and not o.valid],
                           'runs': [o.as_dict() for o in outcomes],
                           'targets': _targets(outcomes)}
    if len(outcomes) > 1:
        out['aggregate'] = aggregate_metrics(good)
        out['aggregate_seeds'] = [o.seed for o in outcomes if o.counted]
        out['per_seed'] = _per_seed(outcomes)
    return out


def results_page(summary: dict[str, Any], command: list[str] | str | None = None,
                 skip_prefixes: tuple[str, ...] = ('evaluated_',),
                 started_load: Sequence[float] | None = None) -> ResultsPage:
    """A results page of ``summary``: per-seed metrics with mean and range, targets k of n.

    ``started_load``: the load average when the first seed started (see ResultsPage).
    """
    name = f"scenario_{summary['scenario']}_{summary['controller'] or 'run'}"
    page = ResultsPage(name, f"Scenario `{summary['scenario']}` with "
                       f"`{summary['controller'] or 'its graph'}`", command=command,
                       started_load=started_load)
    runs = summary['runs']
    failed = summary['failed_seeds']
    invalid = summary.get('invalid_seeds', [])
    page.text(f"Seeds {', '.join(str(s) for s in summary['seeds'])}; "
              + (f"**failed: {', '.join(str(s) for s in failed)}** (counted as not met)."
                 if failed else 'every seed ran to the end.')
              + (f" **Invalid (run checks failed): {', '.join(str(s) for s in invalid)}** "
                 '(counted as not met, left out of mean and range).' if invalid else ''))
    if summary['targets']:
        page.table(['target', 'met'], [[k, f"{v['met']} of {v['of']}"]
                                       for k, v in summary['targets'].items()])
    flat = {r['seed']: flatten_metrics(r['metrics']) for r in runs if 'metrics' in r}
    keys = sorted({k for f in flat.values() for k in f
                   if not k.startswith(skip_prefixes) and not k.startswith('targets_met')})
    agg = summary.get('aggregate', {})
    header = ['metric', *(f'seed {s}' + (' (invalid)' if s in invalid else '') for s in flat)]
    if agg:
        header += ['mean', 'min – max']
    rows = []
    for k in keys:
        row: list[Any] = [k, *(f.get(k) for f in flat.values())]
        if agg:
            a = agg.get(k)
            if a and 'mean' in a:
                mean: Any = a['mean']
                if a.get('non_finite'):
                    mean = (f"{format_number(a['mean'])} ({a['n']} seeds; "
                            f"{a['non_finite']} not finite)")
                row += [mean, f"{a['min']:.4g} – {a['max']:.4g}"]
            elif a:
                row += [f"none finite ({a['non_finite']} seeds)", None]
            else:
                row += [None, None]
        rows.append(row)
    if rows:
        page.table(header, rows)
    for r in runs:
        if 'error' in r:
            page.text(f"Seed {r['seed']} failed: `{r['error']}` (run directory "
                      f"`{r['run_dir']}`).")
        elif r.get('valid') is False:
            page.text(f"Seed {r['seed']} is invalid: its run checks failed (run directory "
                      f"`{r['run_dir']}`).")
            page.table(['check', 'figures', 'threshold'],
                       [[c['name'], _figures(c.get('figures', {})), c.get('threshold', '')]
                        for c in r.get('failed_checks', [])])
    return page


def _figures(figures: dict[str, Any]) -> str:
    return ', '.join(f'{k} {format_number(v) if not isinstance(v, list) else v}'
                     for k, v in figures.items())

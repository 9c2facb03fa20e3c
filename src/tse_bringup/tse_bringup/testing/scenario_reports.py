"""Scenario report functions for tests: a real report on the bag, and one that fails on purpose."""
from __future__ import annotations

from typing import Any

from tse_bringup.run_series import load_run_series

__all__ = ['sample_count_report', 'odd_seed_fails_report']


def sample_count_report(run: Any) -> dict[str, Any]:
    """Samples of T_m in the run's bag, and the target 'has_samples'."""
    s = load_run_series(run, ('die/melt_temperature',))
    n = int(len(s['die/melt_temperature'][0])) if 'die/melt_temperature' in s else 0
    return {'samples': {'melt_temperature': n}, 'targets_met': {'has_samples': n > 0}}


def odd_seed_fails_report(run: Any) -> dict[str, Any]:
    """:func:`sample_count_report`, but a run with an odd seed fails (a report that raises)."""
    if run.seed % 2:
        raise RuntimeError(f'seed {run.seed} refused by the test report')
    return sample_count_report(run)

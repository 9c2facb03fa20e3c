"""Grade change 30 % -> 70 % HDPE1 and back: the naive recipe step against the optimised plan.

Run: .venv/bin/python bench/bench_grade_change.py [--seeds 0 1 2 3 4] [--jobs 2]
     [--mismatch] [--results-dir DIR]

Each run is the ``closed_loop_quality`` loop on the nodes' cores
(:func:`tse_mpc.quality_study.run_grade_changes`): the ch. 6 plant with its material and
lab, the MPC (node defaults) holding the recipe's T_m and P_m, the soft sensor (the shipped
fitted file) and the MI controller in AUTO from 10 min. At 1 h the operator asks for the
70 % grade (MI 3.21), at 4 h for the 30 % grade again (MI 1.83); the run ends at 7 h.

- ``naive``: the MI controller without planning (a rate-limited step of the blend) and the
  MPC set-points stepped at the change;
- ``planned``: the MI controller's optimised transition (LP, :mod:`tse_mpc.grade_transition`)
  and the MPC set-points moved with the plan's predicted die material.

Scored on the simulator's TRUE die MI (:func:`tse_mpc.quality_metrics.measured_off_spec`):
per change the transition time (until the MI has been 10 min in the new grade's +-5 % band),
the off-spec time and mass of the transition (MI in neither grade's band), the time out of
the band after it until the next change (the soft sensor's and the loop's steady errors,
shown apart), and the bound / rate violations of every command as the actuators received
it, at its true spacing (:func:`wire_checks`). Target
(issue 12): the planned change cuts the off-spec mass by at least 30 % against the naive one,
with zero violations, over 5 seeds. A seed that fails is reported, never dropped.

``--mismatch`` runs the same on a line whose HDPE1 has MI 5.5 instead of the 4.9 the
controller's blend model assumes (the plant's material profile overridden).
The profile's unbounded T_m heat-loss drift is off (as in ``bench_soft_sensor.py``).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from concurrent.futures import ProcessPoolExecutor, as_completed

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from tse_bringup.results_page import ResultsPage  # noqa: E402
from tse_mpc.quality_control import QualitySettings  # noqa: E402
from tse_mpc.quality_metrics import measured_off_spec, wire_checks  # noqa: E402
from tse_mpc.quality_study import (MPC_LIMITS, GradeChange, grade_of,  # noqa: E402
                                   run_grade_changes)
from tse_sim.lab_samples import LabSampler  # noqa: E402
from tse_sim.plant import Commands, ExtruderPlant  # noqa: E402
from tse_sim.profile import load_profile  # noqa: E402

T_ENABLE_S = 600.0
#: the controller's grades, from its blend model: the MI set-points the operator types
MI_30, MI_70 = 1.8301458283305128, 3.212858729057578
CHANGES_S = (3600.0, 4 * 3600.0)
DURATION_S = 7 * 3600.0
SERIES_EVERY = 20            # ticks of 0.1 s: the figure's 2 s spacing
WINDOW_S = (-300.0, 2400.0)  # the figure's window around each change
BAND = 0.05                  # a grade's +-5 % MI band (quality_metrics)


def plot(naive: dict, planned: dict, mi_from: float, mi_to: float, path: Path) -> Path:
    """True die MI (naive and planned) and the blend at the die around each change."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex='col',
                             gridspec_kw={'height_ratios': [2, 1]})
    for col, (tc, grades) in enumerate(((CHANGES_S[0], (mi_from, mi_to)),
                                        (CHANGES_S[1], (mi_to, mi_from)))):
        ax, axb = axes[0, col], axes[1, col]
        for mi in grades:
            ax.axhspan(mi * (1 - BAND), mi * (1 + BAND), color='0.85', lw=0)
        for r, colour, label in ((naive, 'tab:red', 'naive step'),
                                 (planned, 'tab:blue', 'optimised plan')):
            s = {k: np.asarray(v) for k, v in r['series'].items()}
            sel = (s['t'] >= tc + WINDOW_S[0]) & (s['t'] <= tc + WINDOW_S[1])
            x = (s['t'][sel] - tc) / 60.0
            ax.plot(x, s['mi_true'][sel], color=colour, label=f'{label}: true MI')
            ax.plot(x, s['mi_soft'][sel], color=colour, lw=0.7, ls=':',
                    label=f'{label}: soft sensor')
            axb.plot(x, 100 * s['blend_die'][sel], color=colour, label=label)
        ax.set_title(f'{grades[0]:.2f} -> {grades[1]:.2f} g/10 min at {tc / 3600:g} h')
        ax.set_ylabel('melt index (g/10 min)')
        axb.set_ylabel('HDPE1 at the die (%)')
        axb.set_xlabel('time from the grade change (min)')
        for a in (ax, axb):
            a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc='center right')
    fig.suptitle(f'Grade change, seed {naive["seed"]}: grey bands are the grades\' +-5 % MI')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _overrides(mismatch: bool) -> dict:
    o = {'noise': {'drift': {'enabled': False}}}
    if mismatch:
        o['material'] = {'hdpe1_melt_index_g_10min': 5.5}
    return o


def run(seed: int, planned: bool, mismatch: bool, keep_series: bool = False) -> dict:
    """One 7-h run; per change the off-spec figures, the wire checks, and (``keep_series``)
    the true MI, soft-sensed MI and blend every 2 s for the figure."""
    plant = ExtruderPlant(load_profile('thesis_ch6', overrides=_overrides(mismatch)), seed=seed)

    def grade(w):
        o = plant.material_offsets(w)
        return grade_of(w, o.melt_index_g_10min, o.die_melt_temperature_c,
                        o.die_melt_pressure_psi)

    g30, g70 = grade(0.3), grade(0.7)
    # the controller's grades are its model's (MI 1.83 / 3.21): the MI set-points the
    # operator types; the recipe T_m / P_m are what the line showed on those grades
    mi30, mi70 = MI_30, MI_70
    target30 = grade_of(0.3, mi30, g30.tm_c - 211.0, g30.pm_psi - 350.0)
    target70 = grade_of(0.7, mi70, g70.tm_c - 211.0, g70.pm_psi - 350.0)
    settings = QualitySettings(planned=planned)
    t0 = time.perf_counter()
    rec = run_grade_changes(
        plant, lambda n, f, w: Commands(n, f, w),
        LabSampler(rng=np.random.default_rng([seed, 7])), target30,
        [GradeChange(CHANGES_S[0], target70), GradeChange(CHANGES_S[1], target30)],
        DURATION_S, planned=planned, quality_settings=settings, enable_at_s=T_ENABLE_S)
    wall = time.perf_counter() - t0
    tick, wire = rec.arrays()
    changes = []
    for (tc, te, a, b) in ((CHANGES_S[0], CHANGES_S[1], mi30, mi70),
                           (CHANGES_S[1], DURATION_S, mi70, mi30)):
        r = measured_off_spec(tick['t'], tick['mi_true'], tick['f_delivered'], tc, te, a, b)
        changes.append({'from': a, 'to': b, **r.to_dict()})
    checks = {}
    for name, col, lo, hi, rate in (
            ('N', 'n_cmd', MPC_LIMITS.minimum[0], MPC_LIMITS.maximum[0], MPC_LIMITS.max_rate[0]),
            ('F', 'f_cmd', MPC_LIMITS.minimum[1], MPC_LIMITS.maximum[1], MPC_LIMITS.max_rate[1]),
            ('blend', 'blend_cmd', settings.blend_min, settings.blend_max, settings.rate_per_s)):
        checks[name] = wire_checks(wire['t'], wire[col], lo, hi, rate, T_ENABLE_S).to_dict()
    series = ({k: tick[k][::SERIES_EVERY].tolist()
               for k in ('t', 'mi_true', 'mi_soft', 'blend_die', 'mi_sp')}
              if keep_series else None)
    return {'seed': seed, 'planned': planned, 'mismatch': mismatch, 'wall_s': wall,
            'changes': changes, 'wire': checks, 'series': series,
            'violations': int(sum(c['bound_violations'] + c['rate_violations']
                                  for c in checks.values())),
            'clamped_by_plant': int(plant.counters['clamped_commands'])}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2, 3, 4])
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--mismatch', action='store_true',
                    help='HDPE1 of the line has MI 5.5 (the controller assumes 4.9)')
    ap.add_argument('--results-dir', default='')
    args = ap.parse_args()
    name = 'grade_change_mismatch' if args.mismatch else 'grade_change'
    page = ResultsPage(name, 'Grade change 30 % <-> 70 % HDPE1: naive step vs optimised plan'
                       + (' (HDPE1 MI 5.5 on the line, 4.9 in the model)' if args.mismatch
                          else ''))
    jobs = [(s, p) for s in args.seeds for p in (False, True)]
    results = []
    print(f'{len(jobs)} runs of {DURATION_S / 3600:g} h sim time, {args.jobs} in parallel',
          flush=True)
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(run, s, p, args.mismatch, s == args.seeds[0]) for s, p in jobs]
        for fut in as_completed(futures):
            r = fut.result()
            results.append(r)
            kg = sum(c['off_spec_kg'] for c in r['changes'])
            print(f'  [{len(results)}/{len(jobs)}] seed {r["seed"]} '
                  f'{"planned" if r["planned"] else "naive"}: off-spec {1000 * kg:.0f} g, '
                  f'violations {r["violations"]}, {r["wall_s"]:.0f} s wall', flush=True)
    by = {(r['seed'], r['planned']): r for r in results}
    rows, met = [], 0
    for s in args.seeds:
        naive, plan = by[(s, False)], by[(s, True)]
        kg_n = sum(c['off_spec_kg'] for c in naive['changes'])
        kg_p = sum(c['off_spec_kg'] for c in plan['changes'])
        cut = 1.0 - kg_p / kg_n if kg_n > 0 else float('nan')
        ok = cut >= 0.30 and plan['violations'] == 0 and naive['violations'] == 0
        met += ok
        fmt = ' / '.join
        rows.append([s,
                     fmt(f'{c["off_spec_s"]:.0f}' for c in naive['changes']),
                     fmt(f'{c["off_spec_s"]:.0f}' for c in plan['changes']),
                     f'{1000 * kg_n:.0f}', f'{1000 * kg_p:.0f}', f'{100 * cut:.1f} %',
                     fmt(f'{c["transition_s"]:.0f}' for c in naive['changes']),
                     fmt(f'{c["transition_s"]:.0f}' for c in plan['changes']),
                     fmt(f'{c["after_s"]:.0f}' for c in naive['changes']),
                     fmt(f'{c["after_s"]:.0f}' for c in plan['changes']),
                     f'{naive["violations"]} / {plan["violations"]}',
                     'yes' if ok else 'NO'])
        print(f'seed {s}: off-spec naive {kg_n * 1000:.0f} g, planned {kg_p * 1000:.0f} g '
              f'(cut {100 * cut:.1f} %, target >= 30 %), off-spec s naive '
              f'{[round(c["off_spec_s"]) for c in naive["changes"]]} planned '
              f'{[round(c["off_spec_s"]) for c in plan["changes"]]}, violations '
              f'{naive["violations"]} / {plan["violations"]}: {"met" if ok else "NOT met"}')
    print(f'target met on {met} of {len(args.seeds)} seeds')
    if args.results_dir:
        page.text('Each seed: one naive and one planned run of 7 h (changes at 1 h and 4 h). '
                  'Transition: until the true die MI has been 10 min in the new grade\'s '
                  '+-5 % band; off-spec: in neither grade\'s band during the transition; '
                  'after: out of the new band after the transition until the next change '
                  '(steady errors of the soft sensor and the loop). Violations: bound and '
                  'rate checks of N, F and the blend as the actuators received them, naive / '
                  'planned. Target: off-spec mass cut >= 30 % with zero violations. Met on '
                  f'{met} of {len(args.seeds)} seeds.')
        page.table(['seed', 'off-spec naive (s, 30->70 / 70->30)', 'off-spec planned (s)',
                    'off-spec mass naive (g)', 'planned (g)', 'cut', 'transition naive (s)',
                    'transition planned (s)', 'after naive (s)', 'after planned (s)',
                    'violations', 'target'], rows)
        fig_dir = Path(args.results_dir) / 'figures'
        fig_dir.mkdir(parents=True, exist_ok=True)
        s0 = args.seeds[0]
        fig = plot(by[(s0, False)], by[(s0, True)], MI_30, MI_70, fig_dir / f'{name}.png')
        page.figure(fig, f'grade change, seed {s0}: true MI, naive and planned', args.results_dir)
        for r in results:
            r.pop('series')
        print(f'results: {page.write(args.results_dir, results)}')
    return 0 if met == len(args.seeds) else 1


if __name__ == '__main__':
    sys.exit(main())

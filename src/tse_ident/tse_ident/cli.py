"""``tse-ident`` (and ``tse ident``): design, excite, fit, validate, report, e2e.

Examples::

    tse-ident design rbs --tau-p 10 --ts 1 --k 2.5 --n-values 120 --levels 120 160 \\
        --hold 60 --seed 1 --channel drive/screw_speed/command --out rbs_n.json
    tse-ident fit run.mcap --input drive/screw_speed --output die/melt_temperature \\
        --transform 'N**1.8' --ts 1 --structure armax --na 2 --nb 2 --nc 2 --nk 1 --json
    tse-ident validate other_run/ --model tm.json
    tse-ident report run/ --model tm.json --out report_tm/

Errors in the data or the request end with exit code 2 and one line on stderr.

``fit`` prints per signal what it filled across gaps (stderr) and stores the samples it used
in the model JSON under ``metadata.samples`` (see :func:`_samples_block`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import excitation_design as xd
from .errors import ConversionError, DataError, GapError, IdentificationError, NaNRunError
from .order_search import order_grid, order_search
from .pem import STRUCTURES, ModelOrders, PolyModel, estimate
from .preprocess import Pipeline, Prepared, parse_transform
from .records import GapFill, IdData, Series, align_with_fills, load_series
from .validation import compare, residual_tests

__all__ = ['build_parser', 'main', 'register']


# ---------------------------------------------------------------------------------------------
# design

def _design(args) -> int:
    rng = np.random.default_rng(args.seed)
    kw = {'unit': args.unit, 'channel': args.channel}
    if args.kind == 'rbs':
        if args.band is not None:
            band = tuple(args.band)
        else:
            if args.tau_p is None or args.ts is None:
                raise ValueError('rbs needs --band or both --tau-p and --ts (eq. 4.9)')
            band = (0.0, xd.upper_band_edge(args.tau_p, args.ts, args.k))
        seq = xd.rbs(args.n_values, band, args.levels, args.hold, rng=rng, **kw)
    elif args.kind == 'prbs':
        seq = xd.prbs(args.bits, args.levels, args.hold, clock_period=args.clock_period,
                      n_periods=args.periods, rng=rng, **kw)
    elif args.kind == 'steps':
        seq = xd.steps(args.values, args.hold, **kw)
    elif args.kind == 'step-test':
        seq = xd.step_test(args.nominal, args.amplitude, args.hold, **kw)
    else:
        seq = xd.stairs(args.center, args.step, args.n_steps, args.hold, **kw)
    if args.lower is not None or args.upper is not None:
        seq.check_bounds(-math.inf if args.lower is None else args.lower,
                         math.inf if args.upper is None else args.upper)
    d = seq.to_dict()
    if args.tau_p is not None:
        lo, hi = xd.sample_time_bounds(args.tau_p)
        d['design']['tau_p'] = args.tau_p
        d['design']['ts_bounds'] = [lo, hi]
        if args.ts is not None:
            d['design']['ts'] = args.ts
            d['design']['ts_ok'] = xd.sample_time_ok(args.tau_p, args.ts)
            d['design']['omega_u_range'] = list(xd.upper_band_range(args.tau_p, args.ts))
    text = json.dumps(d, indent=1)
    if args.out:
        Path(args.out).write_text(text + '\n', encoding='utf-8')
        print(f'{seq.kind}: {seq.n_values} values x {seq.hold_s:g} s = {seq.duration_s:g} s, '
              f'mean {d["mean"]:.4g}, std {d["std"]:.4g} -> {args.out}', file=sys.stderr)
    else:
        print(text)
    return 0


def _timing(args) -> int:
    lo, hi = xd.sample_time_bounds(args.tau_p)
    out = {'tau_p': args.tau_p, 'ts_min': lo, 'ts_max': hi}
    if args.ts is not None:
        out['ts'] = args.ts
        out['ts_ok'] = xd.sample_time_ok(args.tau_p, args.ts)
        out['omega_u_k2'], out['omega_u_k3'] = xd.upper_band_range(args.tau_p, args.ts)
    print(json.dumps(out))
    return 0


# ---------------------------------------------------------------------------------------------
# data

class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keep the description's layout; end every option's help with its default.

    A help text that states its default itself (``default`` in it) is left alone, so options
    whose default is None say in words what happens without them; flags get
    ``(default: off)``.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ''
        if ('default' in text or not action.option_strings or action.required
                or action.default is argparse.SUPPRESS):
            return text
        if action.nargs == 0:
            return f'{text} (default: off)' if action.default is False else text
        return f'{text} (default: %(default)s)'


def _add_data_args(p: argparse.ArgumentParser, with_names: bool = True) -> None:
    p.add_argument('data', help='CSV file or rosbag2 bag (directory, .mcap or .db3)')
    if with_names:
        p.add_argument('--input', required=True, help='input column or topic (e.g. '
                       'drive/screw_speed)')
        p.add_argument('--output', required=True, help='output column or topic (e.g. '
                       'die/melt_temperature)')
        p.add_argument('--transform', default='identity',
                       help="input transform, e.g. 'N**1.8' (eq. 4.5), 'N**-0.2' (eq. 4.7) "
                       "or 'N**(n+1)' / 'N**(n-1)' with --power-law-n")
        p.add_argument('--power-law-n', type=float, default=None,
                       help='power-law index n for N**(n+1) / N**(n-1) (HDPE1: 0.8; '
                       'default: none, only those two transforms need it)')
        p.add_argument('--ewma-alpha', type=float, default=None,
                       help='EWMA weight on the output at the raw rate (eq. 4.11) '
                       '(default: no filter)')
        p.add_argument('--ts', type=float, default=None,
                       help='model sample time (s); resampled with anti-aliasing '
                       '(default: keep the raw time base, --raw-ts)')
        p.add_argument('--no-anti-alias', action='store_true',
                       help='downsample by picking samples (no low-pass)')
        p.add_argument('--detrend', choices=('linear', 'constant', 'none'), default='linear',
                       help='trend removed from input and output over all samples')
    p.add_argument('--raw-ts', type=float, default=None,
                   help='common time base of the raw channels (s) (default: median stamp '
                   'interval of the output, 6 significant digits)')
    p.add_argument('--time-column', default=None, help='CSV time column (s) (default: the '
                   'first of t, time, time_s, t_s, stamp, timestamp in the header)')
    p.add_argument('--t-start', type=float, default=None,
                   help='window start (s) (default: the first time every channel covers with '
                   'a finite value)')
    p.add_argument('--t-end', type=float, default=None,
                   help='window end (s) (default: the last time every channel covers with a '
                   'finite value)')
    p.add_argument('--max-gap', type=float, default=None,
                   help='longest gap bridged (s): interval between messages, or between '
                   'finite values around a NaN/inf run, of one channel; longer is an error '
                   '(default: 5 raw intervals, max(5 x --raw-ts, 5 x the median stamp '
                   'interval of the channel))')


def _load_with_fills(args, pipe: Pipeline
                     ) -> tuple[Prepared, IdData, dict[str, GapFill], dict[str, Series]]:
    """Read, align (zero-order hold) and preprocess the record.

    Returns the prepared data, the aligned raw record (at ``raw_ts``), what the alignment
    filled per signal and the raw series as read (with what reading re-timed). A gap longer
    than the limit is an error that names the channel, where
    the gap starts and how long it is, and points at ``--max-gap``.
    """
    series = load_series(args.data, [pipe.input, pipe.output], time_column=args.time_column)
    raw_ts = args.raw_ts
    if raw_ts is None:
        raw_ts = float(np.median(np.diff(series[pipe.output].t)))
        raw_ts = float(f'{raw_ts:.6g}')
    try:
        data, fills = align_with_fills(series, raw_ts, t_start=args.t_start, t_end=args.t_end,
                                       max_gap_s=args.max_gap)
    except (GapError, NaNRunError) as exc:
        raise type(exc)(f'{exc}; allow longer gaps with --max-gap SECONDS') from None
    return pipe.run(data), data, fills, series


def _load(args, pipe: Pipeline) -> Prepared:
    return _load_with_fills(args, pipe)[0]


def _pipeline(args) -> Pipeline:
    return Pipeline(input=args.input, output=args.output,
                    transform=parse_transform(args.transform, args.power_law_n),
                    ewma_alpha_output=args.ewma_alpha,
                    ts=args.ts, anti_alias=not args.no_anti_alias, detrend=args.detrend)


def _orders(args) -> ModelOrders:
    s = args.structure
    vals = {'na': args.na, 'nb': args.nb, 'nc': args.nc, 'nd': args.nd, 'nf': args.nf}
    defaults = {'arx': dict(na=2, nb=2), 'armax': dict(na=2, nb=2, nc=2),
                'oe': dict(nb=2, nf=2), 'bj': dict(nb=2, nc=2, nd=2, nf=2)}[s]
    kw = {k: (v if v is not None else defaults.get(k, 0)) for k, v in vals.items()}
    return ModelOrders(s, nk=args.nk, **kw)


def _parse_range(text: str) -> list[int]:
    """'1:3' -> [1, 2, 3]; '2' -> [2]; '0,2' -> [0, 2]."""
    out: list[int] = []
    for part in text.split(','):
        if ':' in part:
            a, b = part.split(':')
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def _grid(args) -> list[ModelOrders]:
    spec = {'na': '0', 'nb': '1', 'nc': '0', 'nd': '0', 'nf': '0', 'nk': '1'}
    for item in args.search.split(';') if args.search else []:
        if not item.strip():
            continue
        key, _, val = item.partition('=')
        key = key.strip()
        if key not in spec:
            raise ValueError(f'--search: unknown order {key!r} (use na, nb, nc, nd, nf, nk)')
        spec[key] = val
    return order_grid(args.structure, **{k: _parse_range(v) for k, v in spec.items()})


def _split(prep: Prepared, args) -> tuple[slice, int]:
    n = prep.y.size
    k = int(round(n * args.estimation_fraction))
    if not 0 < k <= n:
        raise DataError(f'--estimation-fraction {args.estimation_fraction} leaves no data')
    start = k if args.validate_on == 'rest' and k < n else 0
    return slice(0, k), start


def _fill_line(name: str, f: GapFill, raw_ts: float) -> str:
    """One human-readable line: what the alignment filled in signal ``name``.

    ``raw_ts`` is the sample time (s) the filled samples are counted at.
    """
    head = f'filled {name}:'
    if f.gaps == 0:
        return f'{head} no gaps (limit {f.limit_s:g} s)'
    how = 'held at the last finite value' if f.method == 'zoh' else 'interpolated'
    return (f'{head} {f.gaps} gap{"s" if f.gaps != 1 else ""} (NaN/inf: {f.nan_gaps}, '
            f'missing messages: {f.gaps - f.nan_gaps}), {f.samples} samples at {raw_ts:g} s '
            f'{how}; longest {f.longest_s:.3g} s between finite samples, from '
            f'{f.longest_start_s:.6g} s (limit {f.limit_s:g} s)')


def _samples_block(prep: Prepared, raw: IdData, fills: dict[str, GapFill], est: slice,
                   vstart: int, detrend: str) -> dict[str, object]:
    """The samples a fit used, stored as ``metadata.samples`` of the model JSON.

    Keys
    ----
    ts_s : float
        Model sample time (s); every index below counts samples at this rate.
    t0_s : float
        Time of sample 0 (s, the record's clock, e.g. sim time; rounded to 1 ns).
    total : int
        Samples after preprocessing (transform, EWMA, resampling, detrending).
    estimation : [start, stop]
        Half-open index range given to the estimator (the first ``--estimation-fraction``).
    validation : [start, stop]
        Half-open index range the fit (eq. 4.8) and one-step fit are scored on; the model
        is simulated from sample 0 either way.
    detrend : str
        Trend removed from input and output over all ``total`` samples.
    raw_ts_s : float
        Sample time of the aligned raw record, where gaps were filled (s).
    raw_total : int
        Samples of the aligned raw record.
    filled : mapping
        Per signal (``--input``, ``--output`` names): :meth:`GapFill.to_dict`, i.e. ``gaps``,
        ``nan_gaps``, ``samples`` (raw samples filled, at ``raw_ts_s``), ``longest_s``,
        ``longest_start_s``, ``limit_s``, ``nan_limit_s`` and ``method`` ('zoh' = held).
    """
    n = int(prep.y.size)
    return {'ts_s': float(prep.ts), 't0_s': round(float(prep.t0), 9), 'total': n,
            'estimation': [int(est.start or 0), int(est.stop)], 'validation': [int(vstart), n],
            'detrend': detrend, 'raw_ts_s': float(raw.ts), 'raw_total': int(raw.n),
            'filled': {k: f.to_dict() for k, f in fills.items()}}


def _fit(args) -> int:
    pipe = _pipeline(args)
    prep, raw, fills, series = _load_with_fills(args, pipe)
    est, vstart = _split(prep, args)
    samples = _samples_block(prep, raw, fills, est, vstart, pipe.detrend)
    meta = {'pipeline': pipe.to_dict(), 'source': str(args.data),
            'u_mean': prep.u_mean, 'y_mean': prep.y_mean,
            'input_nominal': float(pipe.transform.inverse(prep.u_mean)),
            'estimation': {'start': 0, 'stop': est.stop}, 'validate_on': args.validate_on,
            'estimation_fraction': args.estimation_fraction, 't0': prep.t0,
            'samples': samples}
    search_table = None
    if args.search:
        res = order_search(prep.y, prep.u, _grid(args), prep.ts, estimation=est,
                           validation=slice(vstart, None))
        best = res.best(args.criterion)
        orders = best.orders
        search_table = [c.row() for c in res.ranked(args.criterion)]
    else:
        orders = _orders(args)
    model = estimate(prep.y[est], prep.u[est], orders, prep.ts, input_name=pipe.input,
                     output_name=pipe.output, metadata=meta)
    c = compare(model, prep.y, prep.u, start=vstart)
    model = model.replace(fit_percent=c.fit_percent, fit_one_step_percent=c.fit_one_step_percent)
    if args.save:
        Path(args.save).write_text(model.to_json(indent=1) + '\n', encoding='utf-8')
    if args.model_file:
        _export(args, model, pipe, prep)
    # only now: an error before this point must stay the one line on stderr
    for s in series.values():
        if s.retimed or s.dropped:
            print(f're-timed {s.name}: {s.retimed} samples of bursts of equal stamps spread at '
                  f'the median stamp interval, {s.dropped} that did not fit dropped',
                  file=sys.stderr)
    for name, f in fills.items():
        print(_fill_line(name, f, raw.ts), file=sys.stderr)
    n = samples['total']
    print(f'samples: {n} x {prep.ts:g} s from {prep.t0:.6g} s; estimation [0, {est.stop}), '
          f'validation [{vstart}, {n}); detrend {pipe.detrend}', file=sys.stderr)
    if args.model_file:
        print(f'model file written: {args.model_file}', file=sys.stderr)
    if args.json:
        d = model.to_dict()
        if search_table is not None:
            d['search'] = search_table
        print(json.dumps(d, allow_nan=False))
    else:
        _print_model(model, search_table)
    return 0


def _export(args, model: PolyModel, pipe: Pipeline, prep: Prepared) -> None:
    from .model_export import ExportEntry, write_model_file

    in_name = args.input_name or pipe.input.strip('/').split('/')[-1]
    parts = pipe.output.strip('/').split('/')
    out_name = args.output_name or (parts[-2] if parts[-1] == 'filtered' and len(parts) > 1
                                    else parts[-1])
    nominal_in = (args.input_nominal if args.input_nominal is not None
                  else float(pipe.transform.inverse(prep.u_mean)))
    nominal_out = args.output_nominal if args.output_nominal is not None else prep.y_mean
    entry = ExportEntry(model=model, input_name=in_name, output_name=out_name,
                        input_nominal=nominal_in, output_nominal=nominal_out,
                        transform=pipe.transform, form=args.form)
    try:
        write_model_file(args.model_file, [entry], name=args.name or f'{out_name}_{in_name}',
                         description=f'{model.label} identified by tse-ident from {args.data}',
                         provenance={'source': str(args.data), 'pipeline': pipe.to_dict()})
    except ConversionError as exc:
        raise ConversionError(f'{exc}; write the model with --form discrete') from None


def _print_model(model: PolyModel, search_table=None) -> None:
    if search_table:
        print(f'{"model":<22}{"p":>3}{"AIC":>14}{"FPE":>12}{"fit %":>9}')
        for r in search_table[:15]:
            print(f'{r["model"]:<22}{r["n_params"]:>3}{r["aic"]:>14.6g}{r["fpe"]:>12.4g}'
                  f'{r["fit_percent"]:>9.2f}')
        print()
    print(f'{model.label}  ts={model.ts:g} s  N={model.n_samples}')
    stds = np.concatenate([model.A_std[1:], model.B_std[model.nk:], model.C_std[1:],
                           model.D_std[1:], model.F_std[1:]])
    for nm, v, s in zip(model.parameter_names, model.parameters, stds):
        print(f'  {nm:<5} {v: .6g}  +- {s:.3g}')
    print(f'  fit (simulated, eq. 4.8) {model.fit_percent:.2f} %   one-step '
          f'{model.fit_one_step_percent:.2f} %')
    print(f'  AIC {model.aic:.6g}   FPE {model.fpe:.4g}   loss {model.loss:.4g}')


def _read_model(path: str) -> PolyModel:
    try:
        return PolyModel.from_json(Path(path).read_text(encoding='utf-8'))
    except (OSError, json.JSONDecodeError, KeyError) as exc:
        raise DataError(f'{path}: not a tse-ident model JSON ({exc})') from None


def _model_data(args) -> tuple[PolyModel, Prepared, Pipeline]:
    model = _read_model(args.model)
    meta = model.metadata.get('pipeline')
    if meta is None:
        raise DataError(f'{args.model}: no preprocessing pipeline in the model metadata')
    pipe = Pipeline.from_dict(meta)
    prep = _load(args, pipe)
    if abs(prep.ts - model.ts) > 1e-9 * model.ts:
        raise DataError(f'data sample time {prep.ts} s differs from the model ts {model.ts} s')
    return model, prep, pipe


def _validate(args) -> int:
    model, prep, _ = _model_data(args)
    start = int(round(prep.y.size * args.start_fraction))
    c = compare(model, prep.y, prep.u, start=start)
    r = residual_tests(model, prep.y, prep.u, max_lag=args.max_lag, start=start)
    out = {'model': model.label, 'n': int(prep.y.size - start), 'fit_percent': c.fit_percent,
           'fit_one_step_percent': c.fit_one_step_percent, 'ljung_box_q': r.q, 'dof': r.dof,
           'p_value': r.p_value, 'white': r.white, 'acf_outside': r.acf_outside,
           'ccf_outside': r.ccf_outside, 'bound': r.bound}
    if args.json:
        print(json.dumps(out))
    else:
        print(f'{model.label} on {args.data} ({out["n"]} samples)')
        print(f'  fit (simulated, eq. 4.8) {c.fit_percent:.2f} %   one-step '
              f'{c.fit_one_step_percent:.2f} %')
        print(f'  residuals: Ljung-Box Q={r.q:.2f} dof={r.dof} p={r.p_value:.4f} '
              f'({"white" if r.white else "NOT white"}), ACF outside 99 %: {r.acf_outside}, '
              f'CCF outside: {r.ccf_outside}')
    return 0


def _report(args) -> int:
    from .report import write_report

    model, prep, _ = _model_data(args)
    est = model.metadata.get('estimation', {}).get('stop')
    res = write_report(model, prep.y, prep.u, args.out, title=args.title,
                       estimation_stop=est)
    print(str(res.markdown))
    return 0


def _excite(args) -> int:
    try:
        from .excitation_node import main as node_main
    except ImportError as exc:
        raise IdentificationError(f'the excitation node needs ROS 2 (rclpy): {exc}') from None
    files = ','.join(str(Path(f).resolve()) for f in args.sequence)
    ros_args = ['--ros-args', '-p', f'sequence_files:=[{files}]']
    if args.namespace:
        ros_args += ['-r', f'__ns:={args.namespace}']
    for item in args.param or []:
        ros_args += ['-p', item]
    return int(node_main(ros_args) or 0)


# ---------------------------------------------------------------------------------------------
# correlate: lab results against process outputs (thesis sec. 4.4-4.6, Fig. 4.3/4.4)

CORRELATE_DESCRIPTION = """\
Correlate lab results (melt index, viscosity) with the process outputs and
recommend controlled variables (thesis sec. 4.4-4.6, Fig. 4.3 and 4.4).

  1. reads every lab result (std_msgs/Float64MultiArray on NS/quality/lab/result)
     from the bags; bad messages are skipped and counted with the reason; lab
     results in more than one namespace need --namespace;
  2. per lab result: mean and standard deviation of each of --channels (read in
     the same namespace) over its sample window [start, end] (bag stamps, i.e. the
     line's ROS time), and the mean of --blend-channel to group the samples by
     blend; windows with fewer than --min-samples samples or with NaN are dropped
     and listed;
  3. per output: ln(y) = a + b ln(MI) by least squares, and against ln(viscosity)
     for the samples that have one: n, slope, its standard error, --confidence
     interval (Student t), R^2, p-value; the within-window variability per blend;
  4. an output is a controlled-variable candidate when its MI slope interval
     excludes 0, R^2 >= --r2-min and its fitted change over the sampled MI range
     is at least --snr-min times its noise inside a window (RMS within-window
     standard deviation); candidates are ranked by R^2 (ties by |t|).

Writes into --out: correlation.json, correlation.md, fig_4_3_melt_index.png and
fig_4_4_viscosity.png. stdout: the ranking and the recommendation line; stderr:
what was read, skipped and dropped.
Exit codes: 0 done, 1 the data cannot be analysed (one line on stderr), 2 usage.
"""


def _unit_interval(name: str, closed: bool):
    """argparse type: a number in [0, 1] (``closed``) or (0, 1); ``name`` is what it is."""
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'must be a number, got {text!r}') from None
        if not (0.0 <= x <= 1.0 if closed else 0.0 < x < 1.0):
            span = '[0, 1]' if closed else '(0, 1)'
            raise argparse.ArgumentTypeError(f'{name} must be in {span}, got {text}')
        return x
    return parse


def _checked_arg(convert, kind: str, ok, requirement: str):
    """argparse type: ``convert(text)`` (a number of ``kind``) for which ``ok`` holds."""
    def parse(text: str):
        try:
            x = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'must be {kind}, got {text!r}') from None
        if not ok(x):
            raise argparse.ArgumentTypeError(f'must be {requirement}, got {text}')
        return x
    return parse


_non_negative_arg = _checked_arg(float, 'a number', lambda x: math.isfinite(x) and x >= 0.0,
                                 'a finite number >= 0')
_min_samples_arg = _checked_arg(int, 'an integer', lambda n: n >= 2,
                                '>= 2 (a standard deviation)')
_blend_step_arg = _checked_arg(float, 'a number', lambda x: math.isfinite(x) and 0.0 < x <= 1.0,
                               'a mass fraction in (0, 1]')


class _UniqueList(argparse.Action):
    """A list option whose items may not repeat."""

    def __call__(self, parser, namespace, values, option_string=None):
        seen = [v for i, v in enumerate(values) if v in values[:i]]
        if seen:
            parser.error(f'{option_string}: {seen[0]!r} is given twice')
        setattr(namespace, self.dest, list(values))


def _correlate_row(rank: int, o) -> str:
    f = o.mi_fit
    verdict = 'yes' if o.candidate else 'no: ' + '; '.join(o.reasons)
    if f is None:
        return f'{rank:>4}  {o.channel:<26}{"-":>4}  {"-":<30}{"-":>7}{"-":>11}  {verdict}'
    ci = f'{f.slope:.4g} [{f.slope_ci[0]:.4g}, {f.slope_ci[1]:.4g}]'
    return (f'{rank:>4}  {o.channel:<26}{f.n:>4}  {ci:<30}{f.r2:>7.3f}{f.p_value:>11.3g}  '
            f'{verdict}')


def _correlate(args) -> int:
    from .blend_experiment_report import correlation_report

    bags = [str(Path(b)) for b in args.bags]
    rep = correlation_report(bags, Path(args.out), namespace=args.namespace,
                             channels=args.channels, blend_channel=args.blend_channel or None,
                             r2_min=args.r2_min, confidence=args.confidence,
                             snr_min=args.snr_min,
                             min_samples=args.min_samples, blend_step=args.blend_step)
    res, lab, table, out = rep.result, rep.lab, rep.table, rep.out
    # only now: an error before this point must stay the one line on stderr
    print(lab.describe(), file=sys.stderr)
    if table.dropped:
        print(f'dropped {len(table.dropped)} window(s) (listed in correlation.json), first: '
              f'lab result {table.dropped[0].sample}, {table.dropped[0].channel}: '
              f'{table.dropped[0].reason}', file=sys.stderr)
    pct = f'{100 * args.confidence:g} %'
    print(f'{"rank":>4}  {"output":<26}{"n":>4}  {"slope [" + pct + " CI]":<30}{"R^2":>7}'
          f'{"p":>11}  candidate')
    by = {o.channel: o for o in res.outputs}
    for i, ch in enumerate(res.ranking, 1):
        print(_correlate_row(i, by[ch]))
    print(res.recommendation())
    print(f'written: {out / "correlation.json"}, {out / "correlation.md"}, '
          f'{", ".join(str(p) for p in rep.figures.values())}', file=sys.stderr)
    return 0


def _correlate_safe(args) -> int:
    """Run ``correlate``; data that cannot be analysed: one line on stderr, exit code 1."""
    try:
        return _correlate(args)
    except (DataError, IdentificationError, ValueError, OSError) as exc:
        print(f'tse-ident: error: {exc}', file=sys.stderr)
        return 1


SOFTSENSOR_DESCRIPTION = """\
Identify the melt-index soft sensor from a recorded run with lab results.

  1. reads the lab results (NS/quality/lab/result) and the die T_m and P_m,
     the screw speed and the feed rate of the same namespace from BAG, and puts
     the four channels on one --raw-ts time base (zero-order hold; gaps up to
     --max-gap are held, longer ones are an error);
  2. runs the process model (--process-model, the MPC's tse-model/1 file) on the
     measured N and F at --ts and forms the residuals r_T, r_P of the measured
     T_m, P_m (tse_mpc.soft_sensor, the code the node runs);
  3. averages them over each lab sample window and fits ln MI = c0 + a_T r_T +
     a_P r_P (and ln viscosity where measured) by least squares;
  4. writes the tse-soft-sensor/1 file --save for the soft_sensor node.
"""


def _softsensor(args) -> int:
    from .lab_records import read_lab_results
    from .soft_sensor_fit import fit_soft_sensor_report, write_soft_sensor_file

    lab = read_lab_results([args.bag], namespace=args.namespace)
    prefix = f'{lab.namespace.rstrip("/")}/' if lab.namespace not in ('', '/') else '/'
    names = ('die/melt_temperature', 'die/melt_pressure', 'drive/screw_speed',
             'feeder/feed_rate')
    series = load_series(args.bag, [prefix + n for n in names])
    data, fills = align_with_fills(series, args.raw_ts, max_gap_s=args.max_gap)
    fit = fit_soft_sensor_report(data.t, *(data[prefix + n] for n in names), lab.results,
                                 args.process_model, ts_s=args.ts, name=args.name,
                                 record=str(args.bag))
    write_soft_sensor_file(fit.model, args.save)
    # only now: an error before this point must stay the one line on stderr
    print(lab.describe(), file=sys.stderr)
    for name, f in fills.items():
        print(_fill_line(name, f, data.ts), file=sys.stderr)
    print(fit.summary())
    print(f'soft-sensor file written: {args.save}', file=sys.stderr)
    return 0


def _add_softsensor_parser(sub) -> None:
    p = sub.add_parser('softsensor', help='identify the melt-index soft sensor from a run with '
                       'lab results', description=SOFTSENSOR_DESCRIPTION,
                       formatter_class=_HelpFormatter)
    p.add_argument('bag', help='rosbag2 bag (directory or .mcap/.db3) with lab results')
    p.add_argument('--save', required=True, help='tse-soft-sensor/1 file to write (YAML)')
    p.add_argument('--process-model', default='thesis_ch6',
                   help='process model: a shipped name or a tse-model/1 file')
    p.add_argument('--ts', type=float, default=1.0, help='soft-sensor sample time (s)')
    p.add_argument('--raw-ts', type=float, default=0.1,
                   help='time base the four channels are aligned on (s)')
    p.add_argument('--max-gap', type=float, default=None,
                   help='longest gap bridged (s; default: 5 raw intervals)')
    p.add_argument('--namespace', default=None,
                   help='namespace of the line when the bag holds several')
    p.add_argument('--name', default='soft_sensor', help='name stored in the file')
    p.set_defaults(func=_safe(_softsensor))


def _add_correlate_parser(sub) -> None:
    from .quality_correlation import (BLEND_CHANNEL, DEFAULT_BLEND_STEP, DEFAULT_CHANNELS,
                                      DEFAULT_CONFIDENCE, DEFAULT_MIN_SAMPLES,
                                      DEFAULT_R2_MIN, DEFAULT_SNR_MIN)

    c = sub.add_parser('correlate', help='correlate lab results with the process outputs '
                       '(Fig. 4.3/4.4) and recommend controlled variables',
                       description=CORRELATE_DESCRIPTION, formatter_class=_HelpFormatter)
    c.add_argument('bags', nargs='+', metavar='BAG',
                   help='rosbag2 bag(s) with lab results and process outputs (directory, '
                   '.mcap or .db3)')
    c.add_argument('--out', required=True, help='output directory (created if missing)')
    c.add_argument('--channels', nargs='+', action=_UniqueList, default=list(DEFAULT_CHANNELS),
                   metavar='CHANNEL', help='process outputs, resolved in the namespace of the '
                   f'lab results (default: {" ".join(DEFAULT_CHANNELS)})')
    c.add_argument('--r2-min', type=_unit_interval('R^2', closed=True),
                   default=DEFAULT_R2_MIN, help='smallest R^2 against ln(MI) of a candidate')
    c.add_argument('--snr-min', type=_non_negative_arg, default=DEFAULT_SNR_MIN,
                   help="smallest change/noise of a candidate: the fitted output's change over "
                   'the sampled MI range over its RMS within-window standard deviation (0: off)')
    c.add_argument('--confidence', type=_unit_interval('a confidence level', closed=False),
                   default=DEFAULT_CONFIDENCE, help='level of the slope confidence intervals')
    c.add_argument('--namespace', default=None,
                   help='namespace of the line, e.g. /tse (default: the only namespace with '
                   'lab results; required when the bags have several)')
    c.add_argument('--min-samples', type=_min_samples_arg, default=DEFAULT_MIN_SAMPLES,
                   help='fewest samples of an output in a sample window')
    c.add_argument('--blend-channel', default=BLEND_CHANNEL,
                   help="measured blend (mass fraction HDPE1) that groups the samples; '' "
                   'for no grouping (absent from a bag: no groups)')
    c.add_argument('--blend-step', type=_blend_step_arg, default=DEFAULT_BLEND_STEP,
                   help='blend groups: mean blend rounded to this step')
    c.set_defaults(func=_correlate_safe)


# ---------------------------------------------------------------------------------------------
# parser

def _safe(fn):
    """Run a subcommand; bad data or requests give one line on stderr and exit code 2."""
    def run(args) -> int:
        try:
            return int(fn(args) or 0)
        except (DataError, IdentificationError, ValueError, OSError) as exc:
            print(f'tse-ident: error: {exc}', file=sys.stderr)
            return 2
    run.__name__ = fn.__name__
    return run


FIT_DESCRIPTION = """\
Estimate a polynomial model (ARX, ARMAX, OE, BJ) of --output from --input.

What fit does, with the defaults:
  1. reads both channels and samples them onto one time base of --raw-ts
     (default: the output's median stamp interval) by zero-order hold: each
     sample is the last value at or before its time;
  2. fills gaps - NaN/inf runs and missing messages - by holding the last
     finite value, up to --max-gap per gap (default: 5 raw intervals, e.g.
     5 s for a 1 s record, 0.5 s at 10 Hz); a longer gap is an error naming
     the channel, where the gap starts and how long it is. What was filled is
     printed per signal on stderr ("filled NAME: ..." or "... no gaps");
  3. transforms the input (--transform, default identity); EWMA-filters the
     output only with --ewma-alpha; resamples to --ts (anti-alias low-pass)
     only with --ts;
  4. removes a least-squares line from input and output over all samples
     (--detrend linear);
  5. estimates ARMAX(2,2,2) with nk=1 (--structure, --na ... --nk, --search)
     on the first half of the samples (--estimation-fraction 0.5);
  6. scores the simulated fit (eq. 4.8) and the one-step fit on all samples,
     simulating from the first (--validate-on whole; rest: only the samples
     after the estimation part).

stdout: a summary, or with --json one JSON object (the model, as --save
writes it). Its metadata.samples holds ts_s, t0_s, total, the half-open index
ranges estimation and validation, detrend, raw_ts_s, raw_total and, per
signal, what was filled (gaps, samples at raw_ts_s, longest_s, limit_s).
stderr: the fill lines and one "samples:" line.
"""


def _fill(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='ident_command', metavar='SUBCOMMAND', required=True)

    d = sub.add_parser('design', help='design an excitation sequence (JSON)')
    dsub = d.add_subparsers(dest='kind', metavar='KIND', required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument('--hold', type=float, required=True, help='hold time per value (s)')
    common.add_argument('--unit', default='')
    common.add_argument('--channel', default='', help='command topic the sequence is for')
    common.add_argument('--seed', type=int, default=0)
    common.add_argument('--tau-p', type=float, default=None, help='process time constant (s)')
    common.add_argument('--ts', type=float, default=None, help='design sample time (s)')
    common.add_argument('--lower', type=float, default=None, help='refuse values below')
    common.add_argument('--upper', type=float, default=None, help='refuse values above')
    common.add_argument('--out', default=None, help='write JSON here instead of stdout')
    p = dsub.add_parser('rbs', parents=[common], help='random binary sequence')
    p.add_argument('--n-values', type=int, required=True)
    p.add_argument('--levels', type=float, nargs=2, required=True)
    p.add_argument('--band', type=float, nargs=2, default=None,
                   help='omega_L omega_U as fractions of Nyquist')
    p.add_argument('--k', type=float, default=2.5, help='K of eq. 4.9 (2..3)')
    p = dsub.add_parser('prbs', parents=[common], help='maximum-length PRBS')
    p.add_argument('--bits', type=int, required=True)
    p.add_argument('--levels', type=float, nargs=2, required=True)
    p.add_argument('--clock-period', type=int, default=1)
    p.add_argument('--periods', type=int, default=1)
    p = dsub.add_parser('steps', parents=[common], help='explicit list of values')
    p.add_argument('--values', type=float, nargs='+', required=True)
    p = dsub.add_parser('step-test', parents=[common], help='nominal, +a, nominal, -a, nominal')
    p.add_argument('--nominal', type=float, required=True)
    p.add_argument('--amplitude', type=float, required=True)
    p = dsub.add_parser('stairs', parents=[common], help='stairs up and down around a centre')
    p.add_argument('--center', type=float, required=True)
    p.add_argument('--step', type=float, required=True)
    p.add_argument('--n-steps', type=int, required=True)
    d.set_defaults(func=_safe(_design))
    for p in dsub.choices.values():
        p.set_defaults(func=_safe(_design))
    p = dsub.add_parser('timing', help='sample-time rule and eq. 4.9 band for tau_p')
    p.add_argument('--tau-p', type=float, required=True)
    p.add_argument('--ts', type=float, default=None)
    p.set_defaults(func=_safe(_timing))

    e = sub.add_parser('excite', help='play a designed sequence into the plant (ROS node)')
    e.add_argument('sequence', nargs='+', help='sequence JSON file(s) from `design`, one per '
                   'command topic')
    e.add_argument('--namespace', default='/tse', help='node namespace (default /tse)')
    e.add_argument('-p', '--param', action='append', help='extra node parameter name:=value')
    e.set_defaults(func=_safe(_excite))

    f = sub.add_parser('fit', help='estimate a polynomial model', description=FIT_DESCRIPTION,
                       formatter_class=_HelpFormatter)
    _add_data_args(f)
    f.add_argument('--structure', choices=STRUCTURES, default='armax', help='model structure')
    for name in ('na', 'nb', 'nc', 'nd', 'nf'):
        f.add_argument(f'--{name}', type=int, default=None,
                       help=f'order {name} (default: 2 if --structure has it, else 0)')
    f.add_argument('--nk', type=int, default=1, help='input delay (samples)')
    f.add_argument('--search', default=None,
                   help="order grid, e.g. 'na=1:3;nb=1:3;nc=0:2;nk=1:4' (ranked by --criterion; "
                   'default: no search, fit the orders of --na ... --nk)')
    f.add_argument('--criterion', choices=('aic', 'fpe', 'fit'), default='aic',
                   help='ranking of --search')
    f.add_argument('--estimation-fraction', type=float, default=0.5,
                   help='first part of the samples used for estimation, as in the thesis')
    f.add_argument('--validate-on', choices=('whole', 'rest'), default='whole',
                   help='samples the fit %% is scored on: all, or those after the '
                   'estimation part')
    f.add_argument('--json', action='store_true',
                   help='print one JSON object (the model) instead of a summary')
    f.add_argument('--save', default=None,
                   help='write the model JSON here (default: not written)')
    f.add_argument('--model-file', default=None,
                   help='write a tse-model/1 YAML file here (default: not written)')
    f.add_argument('--form', choices=('discrete', 'continuous'), default='discrete',
                   help='model form in the model file')
    f.add_argument('--name', default=None,
                   help='model name in the model file (default: <output name>_<input name>)')
    f.add_argument('--input-name', default=None, help='input name in the model file '
                   '(default: last part of --input, e.g. screw_speed)')
    f.add_argument('--output-name', default=None, help="output name in the model file "
                   "(default: last part of --output, the one before a trailing 'filtered')")
    f.add_argument('--input-nominal', type=float, default=None,
                   help='input operating point in physical units (default: inverse transform '
                   'of the mean transformed input)')
    f.add_argument('--output-nominal', type=float, default=None,
                   help='output operating point (default: mean of the output)')
    f.set_defaults(func=_safe(_fit))

    v = sub.add_parser('validate', help='fit and residual tests of a saved model on a record',
                       formatter_class=_HelpFormatter)
    _add_data_args(v, with_names=False)
    v.add_argument('--model', required=True, help='model JSON from `fit --save`')
    v.add_argument('--start-fraction', type=float, default=0.0,
                   help='score from this fraction of the record on')
    v.add_argument('--max-lag', type=int, default=25, help='lags of the residual tests')
    v.add_argument('--json', action='store_true', help='print one JSON object')
    v.set_defaults(func=_safe(_validate))

    r = sub.add_parser('report', help='figures and a Markdown page for a saved model',
                       formatter_class=_HelpFormatter)
    _add_data_args(r, with_names=False)
    r.add_argument('--model', required=True, help='model JSON from `fit --save`')
    r.add_argument('--out', required=True, help='output directory')
    r.add_argument('--title', default='', help='report title (default: none)')
    r.set_defaults(func=_safe(_report))

    _add_correlate_parser(sub)
    _add_softsensor_parser(sub)

    from .end_to_end import add_parser as add_e2e_parser
    add_e2e_parser(sub)


def build_parser() -> argparse.ArgumentParser:
    """The ``tse-ident`` parser."""
    parser = argparse.ArgumentParser(prog='tse-ident', description=__doc__.split('\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    _fill(parser)
    return parser


def register(subparsers) -> None:
    """Add ``ident`` to the ``tse`` umbrella command line."""
    p = subparsers.add_parser('ident', help='system identification (design, excite, fit, '
                              'validate, report)')
    _fill(p)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tse-ident``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == '__main__':
    sys.exit(main())

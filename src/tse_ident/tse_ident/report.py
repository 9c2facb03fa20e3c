"""Identification report: PNG figures like the thesis's and a Markdown page of tables.

Figures (matplotlib, Agg backend): measured vs simulated and one-step outputs with the
input (Fig. 4.9/4.10), impulse response with its 99 % band (Fig. 4.7), spectra (Fig. 4.8),
residual autocorrelation and input cross-correlation (Fig. 4.11/4.12), step response,
pole-zero map, Bode (with the ``spa`` estimate) and Nyquist (Fig. 5.11-5.19).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .analysis import bode, d2c, pole_zero, step_response  # noqa: E402
from .errors import ConversionError  # noqa: E402
from .nonparametric import impulse_response, spectral_analysis  # noqa: E402
from .pem import PolyModel  # noqa: E402
from .validation import compare, residual_tests  # noqa: E402

__all__ = ['ReportResult', 'write_report']


@dataclass(frozen=True)
class ReportResult:
    """Paths written: the Markdown page and the figures by name."""

    markdown: Path
    figures: dict[str, Path]


def _fmt(x, digits: int = 4) -> str:
    if x is None:
        return 'n/a'
    x = float(x)
    if not math.isfinite(x):
        return 'n/a'
    return f'{x:.{digits}g}'


def _poly_str(p) -> str:
    terms = []
    for i, c in enumerate(p):
        if c == 0.0:
            continue
        terms.append(f'{c:+.4g}' + ('' if i == 0 else f' q^-{i}'))
    return ' '.join(terms) if terms else '0'


def _spoly(p) -> str:
    """Polynomial in descending powers of s."""
    deg = len(p) - 1
    terms = []
    for i, c in enumerate(p):
        k = deg - i
        terms.append(f'{c:+.4g}' + ('' if k == 0 else ' s' if k == 1 else f' s^{k}'))
    return ' '.join(terms)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(model: PolyModel, y, u, out_dir: str | Path, *, title: str = '',
                 validation_start: int = 0, estimation_stop: int | None = None,
                 max_lag: int = 25, n_impulse_lags: int = 30) -> ReportResult:
    """Write figures and ``report.md`` for ``model`` on the record ``(y, u)``.

    Parameters
    ----------
    model : PolyModel
    y, u : array_like
        Preprocessed output and input (deviations) at ``model.ts``.
    out_dir : str or Path
        Created if missing.
    validation_start : int
        First scored sample of the comparison (0: the whole record, as in the thesis).
    estimation_stop : int, optional
        End of the estimation part, drawn as a line in the time-series plot.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    ts = model.ts
    t = np.arange(y.size) * ts
    cmp = compare(model, y, u, start=validation_start)
    res = residual_tests(model, y, u, max_lag=max_lag, start=validation_start)
    imp = impulse_response(y, u, ts, n_lags=n_impulse_lags)
    spa = spectral_analysis(y, u, ts)
    stp = step_response(model)
    pz = pole_zero(model)
    bd = bode(model, spa.omega)
    figs: dict[str, Path] = {}

    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    tv = t[validation_start:]
    ax[0].plot(tv, cmp.y, color='0.4', lw=0.8, label='measured')
    ax[0].plot(tv, cmp.y_sim, 'r', lw=1.2, label=f'simulated, fit {cmp.fit_percent:.1f} %')
    ax[0].plot(tv, cmp.y_one_step, 'b--', lw=0.7,
               label=f'one-step, fit {cmp.fit_one_step_percent:.1f} %')
    if estimation_stop is not None:
        for a in ax:
            a.axvline(estimation_stop * ts, color='k', ls=':', lw=0.8)
    ax[0].set_ylabel(f"{model.output_name}'")
    ax[0].legend(fontsize=8, loc='best')
    ax[0].set_title(title or f'{model.label}: measured and model output')
    ax[1].step(t, u, where='post', color='g', lw=0.8)
    ax[1].set_ylabel(f"{model.input_name}'")
    ax[1].set_xlabel('time (s)')
    figs['timeseries'] = _save(fig, out / 'timeseries.png')

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.stem(imp.lags, imp.g, basefmt=' ')
    ax.axhline(imp.bound, color='r', ls='--', lw=0.8)
    ax.axhline(-imp.bound, color='r', ls='--', lw=0.8, label=f'{imp.confidence:.0%} band')
    ax.set_xlabel('lag (samples)')
    ax.set_ylabel('impulse response')
    ax.set_title(f'Correlation analysis: first significant lag {imp.first_significant_lag}, '
                 f'order hint {imp.order_hint}')
    ax.legend(fontsize=8)
    figs['impulse'] = _save(fig, out / 'impulse.png')

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.loglog(spa.omega, spa.phi_y, 'b', label=f"output {model.output_name}'")
    ax.loglog(spa.omega, spa.phi_u * np.nanmax(spa.phi_y) / np.nanmax(spa.phi_u), 'g--',
              label=f"input {model.input_name}' (scaled)")
    ax.loglog(spa.omega, np.maximum(spa.phi_v, 1e-300), 'r:', label='noise')
    ax.set_xlabel('frequency (rad/s)')
    ax.set_ylabel('power spectrum')
    ax.set_title(f'Spectral analysis (Blackman-Tukey, Hann window M={spa.window})')
    ax.legend(fontsize=8)
    figs['spectra'] = _save(fig, out / 'spectra.png')

    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5))
    ax[0].stem(res.acf_lags, res.acf, basefmt=' ')
    ax[1].stem(res.ccf_lags, res.ccf, basefmt=' ')
    for a in ax:
        a.axhline(res.bound, color='r', ls='--', lw=0.8)
        a.axhline(-res.bound, color='r', ls='--', lw=0.8)
    ax[0].set_title(f'Residual autocorrelation (Ljung-Box Q={res.q:.1f}, dof {res.dof}, '
                    f'p={res.p_value:.3f})')
    ax[1].set_title('Cross-correlation of residuals and input')
    ax[1].set_xlabel('lag (samples)')
    figs['residuals'] = _save(fig, out / 'residuals.png')

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.step(stp.t, stp.y, where='post')
    ax.axhline(stp.dc_gain, color='0.5', ls=':')
    ax.set_xlabel('time (s)')
    ax.set_ylabel(f'{model.output_name} per unit {model.input_name}')
    ax.set_title('Step response' + (' (inverse response)' if stp.inverse_response else ''))
    figs['step'] = _save(fig, out / 'step.png')

    fig, ax = plt.subplots(figsize=(5, 5))
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), 'k:', lw=0.8)
    ax.plot(pz.poles.real, pz.poles.imag, 'bx', ms=9, label='poles')
    ax.plot(pz.zeros.real, pz.zeros.imag, 'ro', mfc='none', ms=9, label='zeros')
    ax.set_aspect('equal', 'datalim')
    ax.axhline(0, color='0.8', lw=0.5)
    ax.axvline(0, color='0.8', lw=0.5)
    ax.legend(fontsize=8)
    ax.set_title('Pole-zero map (z-plane)')
    figs['pole_zero'] = _save(fig, out / 'pole_zero.png')

    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax[0].loglog(bd.omega, bd.magnitude, 'r', label='model')
    ax[0].loglog(spa.omega, np.abs(spa.G), 'k:', label='spectral estimate')
    ax[1].semilogx(bd.omega, bd.phase_deg, 'r')
    ax[1].semilogx(spa.omega, np.degrees(np.unwrap(np.angle(spa.G))), 'k:')
    ax[0].set_ylabel('magnitude')
    ax[1].set_ylabel('phase (deg)')
    ax[1].set_xlabel('frequency (rad/s)')
    ax[0].legend(fontsize=8)
    ax[0].set_title('Bode plot')
    figs['bode'] = _save(fig, out / 'bode.png')

    fig, ax = plt.subplots(figsize=(5.5, 5))
    r = bd.response
    ax.plot(r.real, r.imag, 'r', label='model')
    ax.plot(r.real, -r.imag, 'r--', lw=0.6)
    ax.plot(spa.G.real, spa.G.imag, 'k:', label='spectral estimate')
    ax.plot([-1], [0], 'k+')
    ax.set_xlabel('real')
    ax.set_ylabel('imaginary')
    ax.legend(fontsize=8)
    ax.set_title('Nyquist plot')
    figs['nyquist'] = _save(fig, out / 'nyquist.png')

    md = _markdown(model, cmp, res, imp, stp, pz, figs, title, y.size, validation_start)
    path = out / 'report.md'
    path.write_text(md, encoding='utf-8')
    return ReportResult(path, figs)


def _markdown(model, cmp, res, imp, stp, pz, figs, title, n, validation_start) -> str:
    lines = [f'# {title or "Identification report: " + model.label}', '']
    lines += [f'Model `{model.label}` of `{model.output_name}` from `{model.input_name}`, '
              f'ts = {model.ts:g} s, estimated on {model.n_samples} samples, '
              f'validated on samples {validation_start}..{n - 1}.', '']
    lines += ['A(q) y(t) = B(q)/F(q) u(t) + C(q)/D(q) e(t)', '']
    for name in ('A', 'B', 'C', 'D', 'F'):
        p = getattr(model, name)
        if p.size > 1 or name == 'B':
            lines.append(f'- {name} = {_poly_str(p)}')
    lines += ['', '## Coefficients', '', '| parameter | value | std. error |', '|---|---|---|']
    stds = np.concatenate([model.A_std[1:], model.B_std[model.nk:], model.C_std[1:],
                           model.D_std[1:], model.F_std[1:]])
    for nm, v, s in zip(model.parameter_names, model.parameters, stds):
        lines.append(f'| {nm} | {v:.6g} | {_fmt(s)} |')
    lines += ['', '## Fit and criteria', '', '| quantity | value |', '|---|---|',
              f'| fit, simulated (eq. 4.8, infinite horizon) | {cmp.fit_percent:.2f} % |',
              f'| fit, one-step-ahead prediction | {cmp.fit_one_step_percent:.2f} % |',
              f'| loss (mean squared prediction error) | {_fmt(model.loss)} |',
              f'| noise variance | {_fmt(model.noise_variance)} |',
              f'| AIC | {_fmt(model.aic, 8)} |', f'| FPE | {_fmt(model.fpe)} |',
              f'| iterations / converged | {model.iterations} / {model.converged} |']
    lines += ['', '## Residual tests', '', '| test | value |', '|---|---|',
              f'| 99 % bound | {res.bound:.4g} |',
              f'| autocorrelation lags outside (1..{res.acf_lags[-1]}) | {res.acf_outside} |',
              f'| cross-correlation lags outside (-{res.acf_lags[-1]}..{res.acf_lags[-1]}) | '
              f'{res.ccf_outside} |',
              f'| Ljung-Box Q (dof) | {res.q:.2f} ({res.dof}) |',
              f'| p-value | {res.p_value:.4f} |',
              f'| white at {res.alpha:.0%} | {"yes" if res.white else "no"} |']
    lines += ['', '## Analysis', '', '| quantity | value |', '|---|---|',
              f'| DC gain | {_fmt(stp.dc_gain)} |',
              f'| poles | {", ".join(f"{p:.4g}" for p in pz.poles)} |',
              f'| zeros | {", ".join(f"{z:.4g}" for z in pz.zeros) or "none"} |',
              f'| zeros outside unit circle (non-minimum phase) | '
              f'{", ".join(f"{z:.4g}" for z in pz.zeros_outside) or "none"} |',
              f'| inverse response in the step | {"yes" if stp.inverse_response else "no"} |',
              f'| stable | {"yes" if pz.stable else "no"} |',
              f'| impulse response: first significant lag | {imp.first_significant_lag} |',
              f'| impulse response: order hint | {imp.order_hint} |']
    try:
        c = d2c(model)
        lines.append(f'| continuous (ZOH) | ({_spoly(c.num)}) / ({_spoly(c.den)}) '
                     f'e^(-{c.delay_s:g} s) |')
    except ConversionError as exc:
        lines.append(f'| continuous (ZOH) | not available: {exc} |')
    lines += ['', '## Figures', '']
    for name, p in figs.items():
        lines.append(f'![{name}]({p.name})')
    return '\n'.join(lines) + '\n'

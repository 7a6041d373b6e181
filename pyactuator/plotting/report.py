"""Self-contained HTML report of a diagnosis (images embedded as base64 PNG).

:func:`write_report` writes one file that a person can open anywhere (no external
resource): the verdict (missing effect, whether the residual is noise), the comparison of
the baseline (and of the chosen model) with the data, the ranking of the candidate
effects with their fitted parameters and what each looks like (its ``signature``), the
residual features in words, the error and BIC at each step, the fitted parameters with
standard uncertainties, and the noise-consistency tests.
"""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path

from pyactuator.atomic import write_text_atomic

__all__ = ["write_report", "render_report"]

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1180px;
       color: #222; line-height: 1.45; padding: 0 1em; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; } \
h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
.meta { color: #666; font-size: 0.9em; }
.verdict { padding: 0.8em 1em; border-radius: 6px; margin: 1em 0; font-size: 1.05em; }
.ok { background: #e8f5e9; border: 1px solid #a5d6a7; } .bad { background: #fff3e0; border: 1px solid #ffcc80; }
.scroll { overflow-x: auto; } td.text { min-width: 16em; } td.params { min-width: 13em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.88em; }
th, td { border: 1px solid #ddd; padding: 4px 8px; text-align: left; vertical-align: top; }
th { background: #f5f5f5; } td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.sig td { background: #e8f5e9; } tr.best td { font-weight: bold; }
img { max-width: 100%; border: 1px solid #eee; }
ul.features li { margin-bottom: 0.4em; } .effects { color: #555; font-size: 0.9em; }
.small { font-size: 0.85em; color: #555; }
"""

from pyactuator.plotting.compare import comparison_plot  # noqa: E402
from pyactuator.plotting.diagnose import steps_plot  # noqa: E402


def _png(fig_or_axes) -> str:
    """Base64 PNG of a figure (or of the figure of an axes array) and close it."""
    import numpy as np

    from pyactuator.plotting import pyplot

    obj = fig_or_axes
    if isinstance(obj, (list, tuple)):
        obj = obj[0]
    if isinstance(obj, np.ndarray):
        obj = obj.flat[0]
    fig = obj if hasattr(obj, "savefig") else obj.figure
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    pyplot().close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _e(x) -> str:
    return html.escape(str(x))


def _num(v: float, digits: int = 4) -> str:
    if v is None:
        return "&ndash;"
    try:
        v = float(v)
    except (TypeError, ValueError):
        return _e(v)
    if math.isnan(v):
        return "&ndash;"
    if math.isinf(v):
        return "&infin;" if v > 0 else "-&infin;"
    return f"{v:.{digits}g}"


def _vu(v: float, u: float) -> str:
    if u is None or not math.isfinite(float(u)):
        return f"{_num(v, 5)} <span class='small'>(&plusmn; not determined)</span>"
    rel = f" ({100 * u / abs(v):.2g} %)" if v else ""
    return f"{_num(v, 5)} &plusmn; {_num(u, 2)}<span class='small'>{rel}</span>"


def _nrmse(n: dict) -> str:
    return "<br>".join(f"{_e(k)} {_num(v, 3)}" for k, v in n.items()) or "&ndash;"


def _section_verdict(d, chosen: str, srcs: list[str]) -> list[str]:
    """The report's verdict section (HTML fragments)."""
    parts: list[str] = []
    if d.missing_effect:
        sig = next((c.signature for c in d.candidates if c.effect == d.missing_effect), "")
        what = (f"Missing effect: <b>{_e(d.missing_effect)}</b>"
                + (f" <span class='small'>(looks like: {_e(sig)})</span>" if sig else ""))
    else:
        what = "No candidate effect is significant: the data give no evidence for any of them."
    path = d.error_path()
    err = "NRMSE " + "; ".join(
        f"{_e(ch)}: " + " &rarr; ".join(f"{_e(stage)} {_num(path[stage].get(ch, math.nan), 3)}" for stage in path)
        for ch in path["baseline"])
    resid = ("the residual of <b>" + _e(chosen) + "</b> is consistent with the measurement noise"
             if d.residual_explained else
             "the residual of <b>" + _e(chosen) + "</b> still has structure beyond the noise: "
             "something is missing that no candidate describes (see the tests under 'Is the rest noise?')")
    parts.append(f"<div class='verdict {'ok' if d.residual_explained else 'bad'}'>{what}<br>{resid}.<br>"
                 f"<span class='small'>{err}</span></div>")
    return parts


def _section_comparison_plots(d, chosen: str, srcs: list[str]) -> list[str]:
    """The report's comparison plots section (HTML fragments)."""
    parts: list[str] = []
    parts.append("<h2>Model against data</h2>")
    try:
        cmp_b = d.comparison("baseline")
        parts.append("<p>Baseline fit (free: " + _e(", ".join(d.free)) + "). Residual panels: green band = noise "
                     "(+/-3 sigma of the smoothed residual), coloured spans = regions beyond it, by drive phase.</p>")
        parts.append(f"<img alt='baseline comparison' src='data:image/png;base64,"
                     f"{_png(comparison_plot(cmp_b, title='baseline (' + ', '.join(d.free) + ') vs data'))}'>")
        parts.append(f"<pre class='small'>{_e(cmp_b.summary())}</pre>")
        if not d.residual_explained and not cmp_b.regions and d.chosen is d.baseline:
            parts.append("<p class='small'>No single stretch leaves the noise band, yet the whole-record tests "
                         "below find structure: it is spread over the record (below the noise of any one "
                         "stretch).</p>")
        if d.chosen is not d.baseline:
            cmp_c = d.comparison("chosen")
            parts.append(f"<p>Chosen model: {_e(chosen)}.</p>")
            parts.append(f"<img alt='chosen model comparison' src='data:image/png;base64,"
                         f"{_png(comparison_plot(cmp_c, title=chosen + ' vs data'))}'>")
            parts.append(f"<pre class='small'>{_e(cmp_c.summary())}</pre>")
    except Exception as exc:  # a report must still be written; say what failed
        parts.append(f"<p class='small'>comparison plot not available: {_e(type(exc).__name__)}: {_e(exc)}</p>")
    return parts


def _candidate_table(cands, best_name: str | None) -> list[str]:
    """One step's candidates as an HTML table (best first), with the reason of the rule that
    decided and whether a budget was hit."""
    parts = ["<div class='scroll'><table><tr><th>#</th><th>candidate</th><th>delta BIC</th><th>taken</th>"
             "<th>NRMSE</th><th>effect parameters</th><th>largest contribution</th><th>reason</th>"
             "<th>budget hit</th><th>notes</th><th>looks like</th></tr>"]
    for k, c in enumerate(cands, start=1):
        effp = "<br>".join(f"{_e(n.split('.', 1)[1])} = {_vu(v, c.uncertainties.get(n, math.nan))}"
                           for n, v in c.fitted.items() if "." in n) or "&ndash;"
        cls = "sig" + (" best" if c.effect == best_name else "") if c.significant else ""
        notes = [c.status] + [n for n in c.notes if not n.startswith("fit ") and n != c.reason]
        parts.append(f"<tr class='{cls}'><td class='num'>{k}</td><td>{_e(c.effect)}</td>"
                     f"<td class='num'>{_num(c.delta_bic, 5)}</td><td>{'yes' if c.significant else 'no'}</td>"
                     f"<td class='num'>{_nrmse(c.nrmse)}</td><td class='params'>{effp}</td>"
                     f"<td class='num'>{_num(c.contribution_sigma, 3)} &sigma;</td>"
                     f"<td class='small text'>{_e(c.reason)}</td><td>{'yes' if c.budget_hit else 'no'}</td>"
                     f"<td class='small text'>{_e('; '.join(notes))}</td>"
                     f"<td class='small text'>{_e(c.signature)}</td></tr>")
    parts.append("</table></div>")
    return parts


def _section_ranking(d, chosen: str, srcs: list[str]) -> list[str]:
    """The report's ranking sections, one per step (HTML fragments)."""
    parts: list[str] = []
    parts.append("<h2>Candidates at each step, best first</h2>"
                 "<p class='small'>delta BIC = BIC(current model + candidate) - BIC(current model), with the same "
                 "data-estimated noise for every fit; taken when below -10 (very strong evidence, Kass-Raftery) "
                 "with determined parameters (not at a bound, uncertainty below half the value), or when below 0 "
                 "and it moves R, C or alpha by 5 sigma or more; the reason column is the rule's own. Instrument "
                 "candidates (zero drift, sensor lag) join the instrument, never the physics. &ldquo;largest "
                 "contribution&rdquo;: the largest change of any sample when the effect is switched off at the "
                 "fitted values, in noise sigmas.</p>")
    for s in d.steps:
        if not s.candidates:
            continue
        nxt = next((t for t in d.steps if t.index == s.index + 1), None)
        taken = (nxt.added or (nxt.instrument and next((c.effect for c in s.candidates if c.significant), None))
                 if nxt is not None else None)
        parts.append(f"<h3>on top of step {s.index} ({_e(_step_name(d, s))})</h3>")
        parts += _candidate_table(s.candidates, taken)
    return parts


def _step_name(d, s) -> str:
    name = " + ".join(["baseline"] + [e for e in s.effects if e not in d.model.effect_names])
    return name + (f" + {s.instrument} (instrument)" if s.instrument else "")


def _section_features(d, chosen: str, srcs: list[str]) -> list[str]:
    """The report's features section (HTML fragments)."""
    parts: list[str] = []
    parts.append("<h2>Residual features (in words)</h2>")
    if d.features:
        parts.append("<ul class='features'>")
        for f in d.features:
            eff = (f" <span class='effects'>&rarr; points at: {_e(', '.join(f.effects))}</span>" if f.effects
                   else " <span class='effects'>&rarr; no built-in effect</span>")
            parts.append(f"<li>{_e(f.text)}{eff}</li>")
        parts.append("</ul>")
    else:
        parts.append("<p>None beyond the noise.</p>")
    return parts


def _section_steps(d, chosen: str, srcs: list[str]) -> list[str]:
    """The report's steps section (HTML fragments)."""
    parts: list[str] = []
    parts.append("<h2>Error at each step</h2>")
    parts.append(f"<img alt='steps' src='data:image/png;base64,{_png(steps_plot(d))}'>")
    parts.append("<table><tr><th>step</th><th>model</th><th>NRMSE</th><th>BIC</th><th>delta BIC</th>"
                 "<th>reduced chi<sup>2</sup></th></tr>")
    prev = None
    for s in d.steps:
        parts.append(f"<tr><td class='num'>{s.index}</td><td>{_e(_step_name(d, s))}</td>"
                     f"<td class='num'>{_nrmse(s.nrmse)}</td><td class='num'>{_num(s.bic, 7)}</td>"
                     f"<td class='num'>{_num(s.bic - prev, 5) if prev is not None else '&ndash;'}</td>"
                     f"<td class='num'>{_num(s.fit.chi2_reduced, 4)}</td></tr>")
        prev = s.bic
    last = d.steps[-1]
    if last.candidates:
        best = last.candidates[0]
        parts.append(f"<tr><td class='num'>{last.index + 1}</td><td colspan='5' class='small'>"
                     "no candidate is significant "
                     f"on top of this model (best: {_e(best.effect)}, delta BIC {_num(best.delta_bic, 4)}): the search "
                     "stops</td></tr>")
    parts.append("</table>")
    return parts


def _section_parameters(d, chosen: str, srcs: list[str]) -> list[str]:
    """The report's parameters section (HTML fragments)."""
    parts: list[str] = []
    parts.append("<h2>Fitted parameters (standard uncertainties)</h2><table><tr><th>parameter</th>"
                 "<th>baseline</th>" + (f"<th>{_e(chosen)}</th>" if d.chosen is not d.baseline else "") + "</tr>")
    names = list(d.chosen.values) if d.chosen is not d.baseline else list(d.baseline.values)
    for n in names:
        bv = _vu(d.baseline.values[n], d.baseline.uncertainties[n]) if n in d.baseline.values else "&ndash;"
        row = f"<tr><td>{_e(n)}</td><td class='num'>{bv}</td>"
        if d.chosen is not d.baseline:
            row += f"<td class='num'>{_vu(d.chosen.values[n], d.chosen.uncertainties[n])}</td>"
        parts.append(row + "</tr>")
    parts.append("</table>")
    warn = d.chosen.warnings
    if warn:
        parts.append("<p class='small'>fit warnings: " + _e("; ".join(warn)) + "</p>")
    return parts


def _section_residual_tests_noise(d, chosen: str, srcs: list[str]) -> list[str]:
    """The report's residual tests and noise section (HTML fragments)."""
    parts: list[str] = []
    parts.append("<h2>Is the rest noise?</h2><p class='small'>Per channel, pooled over files, on the residual "
                 "whitened by each channel's AR(p) noise model (estimated from the data alone): variance "
                 "(chi<sup>2</sup> against its chi-square law), Ljung-Box whiteness over 20 lags (allowing for the "
                 "noise model's uncertainty), the switch-synchronous structure (the half periods' sign-weighted "
                 "mean) and the drive powers (the residual regressed on v, v<sup>2</sup>, v<sup>3</sup>); "
                 "family-wise false-alarm rate 1 % over all channels and tests (Bonferroni).</p>")
    parts.append("<table><tr><th>channel</th><th>model</th><th>samples</th><th>chi<sup>2</sup>/n</th><th>p</th>"
                 "<th>Ljung-Box Q</th><th>p</th><th>synchronous T / L</th><th>p</th>"
                 "<th>drive powers P / k</th><th>p</th><th>verdict</th></tr>")
    rows = [("baseline", t) for t in d.baseline_residual_test]
    if d.chosen is not d.baseline:
        rows += [(chosen, t) for t in d.residual_test]
    for who, t in rows:
        parts.append(f"<tr><td>{_e(t.channel)}</td><td>{_e(who)}</td><td class='num'>{t.samples}</td>"
                     f"<td class='num'>{_num(t.chi2_per_sample, 4)}</td><td class='num'>{_num(t.p_variance, 2)}</td>"
                     f"<td class='num'>{_num(t.ljung_box_q, 4)}</td><td class='num'>{_num(t.p_whiteness, 2)}</td>"
                     f"<td class='num'>{_num(t.fold_t, 4)} / {t.fold_dof}</td><td class='num'>{_num(t.p_fold, 2)}</td>"
                     f"<td class='num'>{_num(t.power_chi2, 4)} / {t.power_dof}</td>"
                     f"<td class='num'>{_num(t.p_power, 2)}</td>"
                     f"<td>{'noise' if t.consistent else '<b>structure left</b>'}</td></tr>")
    parts.append("</table>")
    parts.append("<p class='small'>noise models: " + _e("; ".join(
        f"{src}: " + ", ".join(f"{k} {v.to_dict()['model']} sigma {v.sigma:.3g}" for k, v in n.items())
        for src, n in zip(srcs, d.noise))) + "</p>")
    parts.append("<h2>Instrument (not physics)</h2><ul>" + "".join(
        f"<li>{_e(inst.describe())}</li>" for inst in d.chosen.instrument) + "</ul>")
    if d.notes:
        parts.append("<p class='small'>notes: " + _e("; ".join(d.notes)) + "</p>")
    parts.append("<p class='small'>generated by pyactuator diagnose (docs/diagnose.md)</p></body></html>")
    return parts


def render_report(diagnosis, title: str | None = None) -> str:
    """The report's HTML text (see :func:`write_report`)."""
    d = diagnosis
    srcs = [m.source or f"measurement {k}" for k, m in enumerate(d.measurements)]
    title = title or "pyactuator diagnosis"
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{_e(title)}</title><style>{_CSS}</style>"
             "</head><body>", f"<h1>{_e(title)}</h1>",
             f"<p class='meta'>data: {_e(', '.join(srcs))}<br>model: {d.cells} cells, effects "
             f"{_e(', '.join(d.model.effect_names) or 'none')}, coupling {_e(d.model.coupling)}; "
             f"{d.nfev} model evaluations in {d.elapsed_s:.3g} s</p>"]
    chosen = " + ".join(["baseline"] + d.added_effects)
    for section in (_section_verdict, _section_comparison_plots, _section_ranking, _section_features,
                    _section_steps, _section_parameters, _section_residual_tests_noise):
        parts += section(d, chosen, srcs)
    return "\n".join(parts)


def write_report(diagnosis, path: str | Path, title: str | None = None) -> Path:
    """Write the self-contained HTML report of a :class:`pyactuator.inference.diagnose.Diagnosis` to ``path``."""
    p = Path(path)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(p, render_report(diagnosis, title))
    return p

"""Self-contained HTML reports (PNG figures embedded as base64) and ``metrics.json``.

One page per flight (3D trajectory against ground truth, error over time, error against range,
CDF, clock-offset correlation, statistics table) and one per dataset (per-flight table, pooled
statistics, pooled CDF and error against range). Pages open from disk, without a server.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from evproc.eval import stats as st  # noqa: E402
from evproc.eval.dataset import DatasetResult  # noqa: E402
from evproc.evaluate import EvalResult  # noqa: E402

_CSS = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}"
        "th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}img{max-width:100%}"
        ".figs{display:grid;grid-template-columns:1fr 1fr;gap:1em}.note{color:#666}")


def json_safe(obj):
    """Metrics with NaN/inf as null and numpy scalars as Python numbers (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return None if not math.isfinite(float(obj)) else float(obj)
    return obj


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(b64: str, alt: str) -> str:
    alt = html.escape(alt)
    return f'<figure><img alt="{alt}" src="data:image/png;base64,{b64}"><figcaption>{alt}</figcaption></figure>'


def _fmt(v) -> str:
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else f"{v:.4g}"
    return html.escape(str(v))


def _table(rows: list[dict], links: dict[str, str] | None = None) -> str:
    """An HTML table of ``rows``; first-column values found in ``links`` become links."""
    if not rows:
        return "<p class=note>(none)</p>"
    keys = list(rows[0])
    links = links or {}

    def cell(r: dict, k: str) -> str:
        v = r.get(k)
        if k == keys[0] and isinstance(v, str) and v in links:
            return f"<td><a href='{html.escape(links[v])}'>{html.escape(v)}</a></td>"
        return f"<td>{_fmt(v)}</td>"

    head = "".join(f"<th>{html.escape(k)}</th>" for k in keys)
    body = "".join("<tr>" + "".join(cell(r, k) for k in keys) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


_RANGE_LABELS = {"mae_m": "range MAE [m]", "std_m": "range |error| std [m]", "bias_m": "range bias [m]",
                 "rmse_m": "range RMSE [m]", "relative_mean_pct": "relative range error, mean [%]",
                 "relative_median_pct": "relative range error, median [%]"}


def _stats_rows(m: dict) -> list[dict]:
    """The statistics table: one row per figure of merit, with its unit and sample count."""
    ate = m["ate_m"]
    rows = [{"metric": f"ATE {k} [m]", "value": ate[k], "n": ate["n"]}
            for k in ("rmse", "mean", "median", "std", "min", "max")]
    rows += [{"metric": f"ATE {k} [m]", "value": v, "n": ate["n"]} for k, v in m["percentiles_m"].items()]
    for axis, d in (m.get("axis_relative_pct") or {}).items():
        rows.append({"metric": f"relative error {axis}, mean [%]", "value": d["mean_pct"], "n": d["n"]})
    rad = m.get("radial_relative_pct")
    if rad:
        rows.append({"metric": "error / range, mean [%]", "value": rad["mean"], "n": rad["n"]})
    rows += [{"metric": label, "value": m["range"][k], "n": m["range"]["n"]} for k, label in _RANGE_LABELS.items()]
    det = m.get("detection")
    if det:
        rows.append({"metric": "detection rate (windows with a pose / marker visible)", "value": det["rate"],
                     "n": det["n_visible"]})
    cov = m.get("coverage_2_leds")
    if cov:
        rows.append({"metric": "coverage (windows with a pose / >= 2 LEDs visible)", "value": cov["rate"],
                     "n": cov["n_visible"]})
    for k, v in (m.get("attitude_deg") or {}).items():
        rows.append({"metric": f"{k.replace('_abs', '')} error, mean |.| [deg]", "value": v["mean"], "n": v["n"]})
        rows.append({"metric": f"{k.replace('_abs', '')} error, RMSE [deg]", "value": v["rmse"], "n": v["n"]})
    return rows


def _broken(t: np.ndarray, *cols: np.ndarray) -> tuple[np.ndarray, ...]:
    """``t (M,)`` and columns ``(M, ...)`` with a NaN row inserted wherever poses are missing.

    A pose is missing where consecutive matched poses lie more than 1.5 median pose periods
    apart (a detection gap, a dropped outlier, ground truth missing): matplotlib then breaks the
    line there instead of drawing a straight segment across the gap.
    """
    if t.size < 3:
        return (t, *cols)
    dt = np.diff(t)
    cut = np.flatnonzero(dt > 1.5 * np.median(dt)) + 1
    nan_t = np.insert(t.astype(np.float64), cut, np.nan)
    return (nan_t, *(np.insert(np.asarray(c, np.float64), cut, np.nan, axis=0) for c in cols))


def _fig_3d(r: EvalResult) -> str:
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    gt = r.gt if r.gt_path is None else r.gt_path  # every ground-truth sample in the evaluated span
    ax.plot(*gt.T, "k-", lw=1, label="ground truth")
    _, est = _broken(r.t_s, r.est)
    ax.plot(*est.T, "r.-", lw=0.6, ms=2, label="evproc")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.legend()
    ax.set_title("trajectory (camera frame)")
    return _png(fig)


def _fig_time(r: EvalResult) -> str:
    fig, (ax_p, ax) = plt.subplots(2, 1, figsize=(6, 5.5), sharex=True)
    t0 = r.t_s[0]
    t, est, diff, err = _broken(r.t_s - t0, r.est, r.est - r.gt, r.errors_m)
    gt_t, gt = (r.t_s, r.gt) if r.gt_path is None else (r.gt_path_t_s, r.gt_path)
    for k, axis in enumerate("xyz"):
        line, = ax_p.plot(t, est[:, k], ".-", lw=0.6, ms=2, label=f"{axis} evproc")
        ax_p.plot(gt_t - t0, gt[:, k], "-", color=line.get_color(), lw=1.2, alpha=0.4)
        ax.plot(t, diff[:, k], lw=0.8, label=f"{axis} error")
    ax_p.plot([], [], "k-", lw=1.2, alpha=0.4, label="ground truth")
    ax_p.set_ylabel("position [m]"), ax_p.legend(fontsize=7, ncol=2), ax_p.grid(alpha=0.3)
    ax_p.set_title("position and error over time (lines break where poses are missing)")
    ax.plot(t, err, "k-", lw=1, label="|error|")
    ax.set_xlabel("time [s]"), ax.set_ylabel("error [m]"), ax.legend(fontsize=7), ax.grid(alpha=0.3)
    return _png(fig)


def _fig_range(errors: np.ndarray, ranges: np.ndarray, bins: list[dict], title: str) -> str:
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(ranges, errors, ".", ms=2, alpha=0.5, label="poses")
    if bins:
        c = [b["range_mean_m"] for b in bins]
        ax.plot(c, [b["median_m"] for b in bins], "o-", label="bin median")
        ax.plot(c, [b["p90_m"] for b in bins], "s--", label="bin p90")
    ax.set_xlabel("range [m]"), ax.set_ylabel("error [m]"), ax.legend(), ax.grid(alpha=0.3)
    ax.set_title(title)
    return _png(fig)


def _fig_cdf(series: list[tuple[str, np.ndarray]]) -> str:
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for label, e in series:
        x, y = st.cdf(e)
        ax.step(x, y, where="post", label=label)
    ax.set_xlabel("position error [m]"), ax.set_ylabel("fraction of poses"), ax.grid(alpha=0.3)
    ax.set_ylim(0, 1.01), ax.legend(), ax.set_title("CDF of position error")
    return _png(fig)


def _fig_xcorr(r: EvalResult) -> str | None:
    o = r.offset
    if o.lags_s is None or o.corr is None:
        return None
    fig, ax = plt.subplots(figsize=(6, 3.0))
    # POSIX-sized offsets would swamp the axis; show them relative to a whole second.
    base = float(np.floor(o.offset_s))
    ax.plot(o.lags_s - base, o.corr, lw=0.8)
    ax.axvline(o.offset_s - base, color="r", lw=0.8)
    ax.set_xlabel(f"offset - {base:.0f} [s]"), ax.set_ylabel("correlation"), ax.grid(alpha=0.3)
    ax.set_title(f"clock offset search ({o.method}): {o.offset_s:.4f} s")
    return _png(fig)


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>{body}</body></html>\n")


def flight_html(r: EvalResult) -> str:
    m = r.metrics
    figs = [_img(_fig_3d(r), "3D trajectory against ground truth"), _img(_fig_time(r), "error over time"),
            _img(_fig_range(r.errors_m, r.ranges_m, m["error_vs_range"], "error against range"), "error against range"),
            _img(_fig_cdf([(r.name, r.errors_m)]), "CDF of position error")]
    xc = _fig_xcorr(r)
    if xc:
        figs.append(_img(xc, "clock offset cross-correlation"))
    c = m["counts"]
    body = (f"<p>poses {html.escape(m['poses'])} against {html.escape(m['ground_truth'])} ({m['gt_format']}); "
            f"{c['matched']} of {c['poses']} poses matched ({c['outside_gt']} outside ground truth, "
            f"{c['in_gt_gap']} in gaps, {c['flagged_excluded']} flagged outliers excluded); "
            f"{html.escape(m['clock_offset']['description'])}; alignment {m['alignment']['mode']}.</p>"
            + ("<p><b>Range only</b>: the observer's attitude is unknown, so errors are range errors "
               "(each estimate against the GNSS distance along its own bearing).</p>"
               if m.get("mode") == "range-only" else "")
            + "".join(f"<p class=note>{html.escape(n)}</p>" for n in m.get("notes", []))
            + (f"<p class=note>association: {html.escape(m['association'])}</p>" if m.get("association") else "")
            + "<h2>Statistics</h2>" + _table(_stats_rows(m))
            + "<h2>Error against range</h2>" + _table(m["error_vs_range"])
            + ("<h2>Error by LEDs seen</h2>" + _table(m["by_leds_seen"]) if m.get("by_leds_seen") else "")
            + "<h2>Figures</h2><div class=figs>" + "".join(figs) + "</div>")
    return _page(f"evproc evaluation: {r.name}", body)


def dataset_html(d: DatasetResult, links: dict[str, str]) -> str:
    table = _table(d.table, links)
    err = np.concatenate([r.errors_m for r in d.flights])
    ranges = np.concatenate([r.ranges_m for r in d.flights])
    figs = [_img(_fig_cdf([("pooled", err)] + [(r.name, r.errors_m) for r in d.flights]), "CDF of position error"),
            _img(_fig_range(err, ranges, d.pooled["error_vs_range"], "pooled error against range"),
                 "error against range")]
    body = ("<h2>Flights</h2>" + table
            + f"<h2>Pooled over all {d.pooled['ate_m']['n']} poses</h2>"
            + f"<p class=note>Mean of per-flight RMSE (not pooled): {d.pooled['mean_of_flight_rmse_m']:.4g} m</p>"
            + _table(_stats_rows(d.pooled)) + "<h2>Pooled error against range</h2>" + _table(d.pooled["error_vs_range"])
            + "<div class=figs>" + "".join(figs) + "</div>")
    return _page(f"evproc dataset evaluation: {d.name}", body)


def write_flight_report(r: EvalResult, out_dir: str | Path) -> Path:
    """Write ``index.html`` and ``metrics.json`` for one flight; returns the HTML path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(json_safe(r.metrics), indent=2))
    page = out / "index.html"
    page.write_text(flight_html(r))
    return page


def write_dataset_report(d: DatasetResult, out_dir: str | Path) -> Path:
    """Write the dataset page, its ``metrics.json`` and one sub-folder per flight."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    links = {}
    for r in d.flights:
        write_flight_report(r, out / "flights" / r.name)
        links[r.name] = f"flights/{r.name}/index.html"
    (out / "metrics.json").write_text(json.dumps(json_safe(d.to_dict()), indent=2))
    page = out / "index.html"
    page.write_text(dataset_html(d, links))
    return page

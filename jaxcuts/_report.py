"""Summaries of a sweep's ``results.jsonl``: a Markdown table and a plot (``jaxcuts report DIR``).

Rows are grouped by scene, method and parameters, all but the seed (the medians run over seeds and
any other repetition). For each group the table gives the medians of cut size, search steps,
over-split nodes, render time (``time_total_s``) and, when the sweep asked for accuracy, the
relative luminance error (mean and p95 over the sampled pixels, docs/design.md §3).

Against Lightcuts: a group is compared with the Lightcuts group of the same scene, overrides,
resolution, samples, ``error_ratio`` and ``max_cut`` (method options such as ``block_size`` are
ignored in the match). With ``c, a`` Lightcuts' search steps and time and ``d, b`` the method's,
the table gives the plain ratios ``c/d`` and ``a/b`` and the paper's "steps saved" ``(c - d)/d``
and "speed-up" ``(a - b)/b`` (Table 2 of the paper; docs/design.md §4).
"""

from __future__ import annotations

import json
import math
import statistics
import sys
from collections import Counter, defaultdict
from pathlib import Path

from ._batch import RESULTS, canonical_json, read_results

_COLUMNS = ("cut_size_mean", "search_steps_mean", "over_split_mean", "time_total_s")
_SHORT = dict(error_ratio="er", max_cut="max_cut", grid_res="grid", angle_deg="angle", spp="spp")


def _median(values):
    vals = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)
            and math.isfinite(float(v))]
    return statistics.median(vals) if vals else None


def _fmt(v, digits=3):
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    if abs(v) >= 100:
        return f"{v:.1f}"
    return f"{v:.{digits}g}"


def _pct(v):
    return "—" if v is None else f"{100 * v:+.1f}%"


def _group_key(p: dict) -> str:
    q = {k: v for k, v in p.items() if k not in ("seed", "accuracy")}
    return canonical_json(q)


def _lightcuts_key(p: dict) -> str | None:
    if p.get("error_ratio") is None:  # exact: not comparable by parameters
        return None
    q = dict(p, method="lightcuts", grid_res=None, angle_deg=None, options={})
    return _group_key(q)


def summarise(rows: list[dict]) -> list[dict]:
    """Group rows (scene, method, parameters but the seed) and take medians.

    **Returns:** one dict per group, in the order of first appearance, with ``scene``, ``method``,
    ``params`` (of the first row), ``jobs``, ``ok``, ``failed``, the medians ``cut``, ``steps``,
    ``over_split``, ``time_s``, ``time_search_s``, ``error_mean``, ``error_p95``,
    ``error_signed_mean``, and, when a matching Lightcuts group exists, ``steps_ratio`` (c/d),
    ``time_ratio`` (a/b), ``steps_saved`` ((c-d)/d), ``speed_up`` ((a-b)/b), ``cut_ratio``
    (method / Lightcuts).
    """
    groups: dict[str, dict] = {}
    for r in rows:
        p = r.get("params") or {}
        key = canonical_json([r.get("scene_name"), _group_key(p)])
        g = groups.setdefault(key, dict(scene=r.get("scene_name"), method=p.get("method", r.get("method")),
                                        params=p, rows=[], lc_key=None))
        g["rows"].append(r)
    out = []
    for g in groups.values():
        ok = [r for r in g["rows"] if r.get("status") == "ok"]
        st = [r.get("stats") or {} for r in ok]
        acc = [r.get("accuracy") or {} for r in ok]
        s = dict(scene=g["scene"], method=g["method"], params=g["params"], jobs=len(g["rows"]), ok=len(ok),
                 failed=len(g["rows"]) - len(ok),
                 cut=_median(x.get("cut_size_mean") for x in st),
                 steps=_median(x.get("search_steps_mean") for x in st),
                 over_split=_median(x.get("over_split_mean") for x in st),
                 time_s=_median(x.get("time_total_s") for x in st),
                 time_search_s=_median(x.get("time_search_s") for x in st),
                 error_mean=_median(a.get("error_mean") for a in acc),
                 error_p95=_median(a.get("error_p95") for a in acc),
                 error_signed_mean=_median(a.get("error_signed_mean") for a in acc))
        s["_key"] = canonical_json([g["scene"], _group_key(g["params"])])
        s["_lc"] = _lightcuts_key(g["params"])
        out.append(s)
    by_key = {s["_key"]: s for s in out}
    for s in out:
        lc = by_key.get(canonical_json([s["scene"], s["_lc"]])) if s["_lc"] else None
        if lc is None or lc is s or s["method"] == "lightcuts":
            continue
        c, d, a, b = lc["steps"], s["steps"], lc["time_s"], s["time_s"]
        s["steps_ratio"] = c / d if c is not None and d else None
        s["steps_saved"] = (c - d) / d if c is not None and d else None
        s["time_ratio"] = a / b if a is not None and b else None
        s["speed_up"] = (a - b) / b if a is not None and b else None
        s["cut_ratio"] = s["cut"] / lc["cut"] if s["cut"] is not None and lc["cut"] else None
    for s in out:
        s.pop("_key"), s.pop("_lc")
    return out


def _param_label(p: dict, varying: set) -> str:
    parts = []
    if "resolution" in varying and (p.get("width") or p.get("height")):
        parts.append(f"{p.get('width')}x{p.get('height')}")
    for k in ("error_ratio", "max_cut", "grid_res", "angle_deg", "spp"):
        if k in varying and p.get(k) is not None:
            parts.append(f"{_SHORT[k]}={p[k]:g}" if isinstance(p[k], float) else f"{_SHORT[k]}={p[k]}")
    for k, v in sorted((p.get("overrides") or {}).items()):
        if f"overrides.{k}" in varying:
            parts.append(f"{k}={v}")
    for k, v in sorted((p.get("options") or {}).items()):
        parts.append(f"{k}={v}")
    return " ".join(parts) or "—"


def _varying(rows: list[dict]) -> set:
    values: dict[str, set] = defaultdict(set)
    for r in rows:
        p = r.get("params") or {}
        for k in ("error_ratio", "max_cut", "grid_res", "angle_deg", "spp"):
            if p.get(k) is not None:
                values[k].add(json.dumps(p[k]))
        for k, v in (p.get("overrides") or {}).items():
            values[f"overrides.{k}"].add(json.dumps(v))
        values["resolution"].add(json.dumps([p.get("width"), p.get("height")]))
    # a parameter is shown in the labels when it takes more than one value in the file
    return {k for k, v in values.items() if len(v) > 1}


def markdown(rows: list[dict], *, title: str = "Sweep report") -> str:
    """The Markdown report of `rows` (see `summarise`)."""
    groups = summarise(rows)
    varying = _varying(rows)
    ok = sum(1 for r in rows if r.get("status") == "ok")
    versions = sorted({str(r.get("jaxcuts_version")) for r in rows})
    lines = [f"# {title}", "",
             f"{len(rows)} jobs: {ok} ok, {len(rows) - ok} failed; jaxcuts {', '.join(versions) or '?'}. "
             "Medians over seeds. c/d: Lightcuts' search steps over the method's; a/b: the same for render "
             "time; steps saved (c-d)/d and speed-up (a-b)/b as in the paper's Table 2. Times are "
             "`time_total_s` of each render, JIT compilation included for a worker's first job of a "
             "kind (use several seeds, or a warm compilation cache, for timings).", ""]
    head = ["scene", "method", "params", "jobs", "failed", "cut", "steps", "over-split", "time s",
            "err mean", "err p95", "err signed", "cut/LC", "c/d steps", "a/b time", "steps saved", "speed-up"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join(["---"] * 3 + ["---:"] * (len(head) - 3)) + "|")
    for g in sorted(groups, key=lambda g: (str(g["scene"]), str(g["method"]))):
        err = lambda v: "—" if v is None else f"{100 * v:.2f}%"  # noqa: E731
        cells = [str(g["scene"]), str(g["method"]), _param_label(g["params"], varying), str(g["jobs"]),
                 str(g["failed"]), _fmt(g["cut"]), _fmt(g["steps"]), _fmt(g["over_split"]), _fmt(g["time_s"]),
                 err(g["error_mean"]), err(g["error_p95"]), err(g["error_signed_mean"]),
                 _fmt(g.get("cut_ratio")), _fmt(g.get("steps_ratio")), _fmt(g.get("time_ratio")),
                 _pct(g.get("steps_saved")), _pct(g.get("speed_up"))]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    errors = Counter((r.get("error") or "?").splitlines()[0][:200] for r in rows if r.get("status") != "ok")
    if errors:
        lines += ["", "## Failed jobs", "", "| count | error |", "|---:|---|"]
        for msg, n in errors.most_common():
            lines.append(f"| {n} | {msg.replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path) -> Path | None:
    """Horizontal bars of median render time and search steps per (scene, method, params) group,
    coloured by method. Returns the path, or None when no job succeeded."""
    groups = [g for g in summarise(rows) if g["ok"]]
    if not groups:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    varying = _varying(rows)
    groups.sort(key=lambda g: (str(g["scene"]), str(g["method"])))
    labels = [f"{g['scene']} · {g['method']} {_param_label(g['params'], varying).strip('—')}".strip()
              for g in groups]
    methods = sorted({str(g["method"]) for g in groups})
    colours = {m: plt.cm.tab10(i % 10) for i, m in enumerate(methods)}
    fig, axes = plt.subplots(1, 2, figsize=(11, 1.2 + 0.32 * len(groups)), sharey=True)
    for ax, key, name in ((axes[0], "time_s", "render time (s, median)"),
                          (axes[1], "steps", "search steps per point (median)")):
        vals = [g[key] if g[key] is not None else 0.0 for g in groups]
        ax.barh(range(len(groups)), vals, color=[colours[str(g["method"])] for g in groups])
        ax.set_xlabel(name)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(groups)), labels, fontsize=8)
    axes[0].invert_yaxis()
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours[m]) for m in methods]
    fig.legend(handles, methods, loc="upper center", ncol=len(methods), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def report(out_dir, *, plot_png: bool = True) -> str:
    """Summarise ``DIR/results.jsonl``: write ``DIR/report.md`` (and ``DIR/report.png``).

    **Arguments:**

    - `out_dir`: a directory written by `jaxcuts.run_sweep` / ``jaxcuts batch``.
    - `plot_png`: also draw the plot (matplotlib, imported only here).

    **Returns:** the Markdown text.
    """
    out = Path(out_dir)
    if not (out / RESULTS).is_file():
        from ._batch import SweepError

        raise SweepError(f"{out}: no {RESULTS} (run `jaxcuts batch SWEEP --out {out}` first)")
    rows = read_results(out)
    sweeps = sorted({str(r.get("sweep")) for r in rows if r.get("sweep")})
    text = markdown(rows, title=f"Sweep report: {', '.join(sweeps) or out.name}")
    tmp = out / "report.md.tmp"
    tmp.write_text(text)
    tmp.replace(out / "report.md")
    if plot_png:
        plot(rows, out / "report.png")
    return text


def cli_setup(p) -> None:
    """Options of ``jaxcuts report DIR``."""
    p.add_argument("dir", help="output directory of `jaxcuts batch` (holds results.jsonl)")
    p.add_argument("--no-plot", action="store_true", help="do not write report.png")


def cli_main(args) -> int:
    """Print the report's Markdown on stdout (and write DIR/report.md, DIR/report.png)."""
    text = report(args.dir, plot_png=not args.no_plot)
    sys.stdout.write(text)
    print(f"jaxcuts report: wrote {Path(args.dir) / 'report.md'}"
          + ("" if args.no_plot else f" and {Path(args.dir) / 'report.png'}"), file=sys.stderr)
    return 0

"""Reports of SIL results: Markdown tables, the PNG figure, the perturbation sweep, failure blame.

Everything reads the JSON document `nsl_eval.sil.evaluate` returns (or its file); only the figure
re-renders scenarios, to draw the example overlays.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["markdown_table", "family_table", "markdown_report", "pick_examples", "overlay", "figure",
           "sweep_table", "sweep_figure", "blame", "blame_table"]

_COLORS = {"neurosymland": "#1f77b4", "detfol": "#9467bd", "safe-mask": "#ff7f0e", "flow": "#2ca02c"}


def _fmt(v: Any, nd: int = 1) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def markdown_table(doc: dict[str, Any]) -> str:
    """The headline table: per method Safe / Land (scenarios), Succ, MOD median and P20 (px), and the
    runs that landed within 2 m of a person or dog / with a slope or step in the touchdown disk."""
    n = doc["scenarios"]
    lines = [f"| method | Safe / Land (of {n}) | Succ | safe runs (of {n * doc['runs']}) | MOD median (px) | MOD P20 (px) "
             "| runs near person/dog | runs on relief |",
             "|---|---|---|---|---|---|---|---|"]
    for m, s in doc["methods"].items():
        lines.append(f"| {m} | {s['safe']} / {s['land']} | {s['succ']:.3f} | {s['safe_runs']} | "
                     f"{_fmt(s['mod_median_px'])} | {_fmt(s['mod_p20_px'])} | {_count(s, 'near_living_runs')} | "
                     f"{_count(s, 'terrain_runs')} |")
    return "\n".join(lines)


def _count(stats: dict[str, Any], key: str) -> str:
    """A run count of the summary, '-' where the result predates it or did not measure it."""
    v = stats.get(key)
    return "-" if v is None else str(v)


def family_table(doc: dict[str, Any]) -> str:
    """Safe scenarios per terrain family and method, as `safe / scenarios` (MOD median in brackets)."""
    methods = list(doc["methods"])
    lines = ["| family | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for fam, per in doc["families"].items():
        cells = []
        for m in methods:
            s = per.get(m)
            cells.append("-" if s is None else f"{s['safe']}/{s['scenarios']} ({_fmt(s['mod_median_px'], 0)})")
        lines.append(f"| {fam} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_report(doc: dict[str, Any]) -> str:
    """Both tables with a header naming the configuration, and the failing scenarios per method."""
    head = (f"SIL `{doc['suite']}`: {doc['scenarios']} scenarios x {doc['runs']} runs, perception `{doc['perception']}`, "
            f"perturbation `{doc['perturb']}`" + (f" (strength {doc['strength']})" if doc["perturb"] != "none" else "")
            + f", mission `{doc['mission']}`, seed {doc['seed']}.")
    fails = "\n".join(f"- {m}: {', '.join(map(str, v)) if v else 'none'}" for m, v in doc["failures"].items())
    return (f"{head}\n\n{markdown_table(doc)}\n\nPer terrain family: safe scenarios / scenarios (MOD median px).\n\n"
            f"{family_table(doc)}\n\nScenarios not safe by majority of runs:\n\n{fails}\n")


# ------------------------------------------------------------------------------------ figure
def pick_examples(doc: dict[str, Any]) -> dict[str, dict[str, tuple[int, int] | None]]:
    """Per method, one safe run and one failed run to draw, preferring scenarios no other method's
    example uses (so the figure shows different scenes).

    Success: the safe run with the median MOD. Failure: a failed run of the scenario the method
    fails most often (ties: lowest index), an unsafe landing before a refusal to land.
    Returns {method: {"success": (index, run) or None, "failure": (index, run) or None}}.
    """
    out: dict[str, dict[str, tuple[int, int] | None]] = {}
    used: set[int] = set()

    def first_unused(cands: list[tuple[int, int]]) -> tuple[int, int] | None:
        for c in cands:
            if c[0] not in used:
                used.add(c[0])
                return c
        return cands[0] if cands else None

    for m in doc["methods"]:
        ok, bad = [], []
        for sc in doc["per_scenario"]:
            runs = sc["runs"][m]
            n_bad = sum(not r["safe"] for r in runs)
            for r in runs:
                if r["safe"]:
                    ok.append((r["mod_px"] or 0.0, sc["index"], r["run"]))
                else:
                    bad.append((-n_bad, not r["land"], sc["index"], r["run"]))
        ok.sort()
        mid = len(ok) // 2
        ok_order = [(i, r) for _, i, r in ok[mid:] + ok[:mid][::-1]]  # the median first, then outwards
        bad.sort()
        out[m] = {"success": first_unused(ok_order), "failure": first_unused([(i, r) for *_, i, r in bad])}
    return out


def overlay(rgb: np.ndarray, safe_mask: np.ndarray, boundary: np.ndarray, touchdown: Sequence[float] | None) -> np.ndarray:
    """(H, W, 3) uint8: the frame with the ground-truth safe zone tinted green, obstacle boundary red,
    and the touchdown point as a ring (white outline) when there is one."""
    import cv2

    img = rgb.astype(np.float32).copy()
    sm = np.asarray(safe_mask, bool)
    img[sm] = img[sm] * 0.55 + np.array([40, 220, 60], np.float32) * 0.45
    b = np.asarray(boundary)
    if b.dtype == bool:
        img[b] = (255, 40, 40)
    out = np.clip(img, 0, 255).astype(np.uint8)
    if touchdown is not None:
        c = (int(round(touchdown[0])), int(round(touchdown[1])))
        cv2.circle(out, c, 11, (255, 255, 255), 4, cv2.LINE_AA)
        cv2.circle(out, c, 11, (230, 0, 230), 2, cv2.LINE_AA)
        cv2.drawMarker(out, c, (230, 0, 230), cv2.MARKER_CROSS, 10, 2)
    return out


def _run_entry(doc: dict[str, Any], method: str, index: int, run: int) -> dict[str, Any]:
    sc = next(s for s in doc["per_scenario"] if s["index"] == index)
    return next(r for r in sc["runs"][method] if r["run"] == run) | {"family": sc["family"]}


def figure(doc: dict[str, Any], out: str | Path, *, examples: bool = True, cache_dir: str | None = None) -> Path:
    """Writes the PNG: bars of Succ and MOD per method, then a success and a failure overlay per method.

    The overlays re-render the scenarios (deterministic) with the run's perturbation, or read them
    from the evaluation's render cache `cache_dir`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(doc["methods"])
    ex = pick_examples(doc) if examples else {}
    ncols = max(3, len(methods))
    rows = 3 if ex else 1
    fig = plt.figure(figsize=(3.9 * ncols, 3.3 * rows + 0.5), dpi=72)
    gs = fig.add_gridspec(rows, ncols)
    cols = [_COLORS.get(m, "#777777") for m in methods]
    ax = fig.add_subplot(gs[0, 0])
    succ = [doc["methods"][m]["succ"] for m in methods]
    ax.bar(methods, succ, color=cols)
    for i, m in enumerate(methods):
        s = doc["methods"][m]
        ax.text(i, succ[i] + 0.01, f"{s['safe']}/{doc['scenarios']}", ha="center", va="bottom", fontsize=9)
    ax.set_ylim(0, 1.08)
    ax.set_ylabel("Succ (safe scenarios / scenarios)")
    ax.set_title("Succ")
    ax.tick_params(axis="x", labelrotation=20)
    ax = fig.add_subplot(gs[0, 1])
    x = np.arange(len(methods))
    med = [doc["methods"][m]["mod_median_px"] or 0 for m in methods]
    p20 = [doc["methods"][m]["mod_p20_px"] or 0 for m in methods]
    ax.bar(x - 0.2, med, 0.4, color=cols, label="median")
    ax.bar(x + 0.2, p20, 0.4, color=cols, alpha=0.45, hatch="//", label="P20")
    ax.set_xticks(x, methods, rotation=20)
    ax.set_ylabel("px to the nearest obstacle boundary")
    ax.set_title("MOD over safe runs (solid median, hatched P20)")
    ax = fig.add_subplot(gs[0, 2:])
    fams = list(doc["families"])
    w = 0.8 / len(methods)
    for j, m in enumerate(methods):
        vals = [doc["families"][f].get(m, {}).get("succ", 0) for f in fams]
        ax.bar(np.arange(len(fams)) + (j - (len(methods) - 1) / 2) * w, vals, w, color=cols[j], label=m)
    ax.set_xticks(np.arange(len(fams)), [f.replace("_", "\n") for f in fams], fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_title("Succ per terrain family")
    ax.legend(fontsize=7, ncols=2)
    if ex:
        from .sil import SilConfig, render

        cfg = SilConfig(suite=doc["suite"], runs=doc["runs"], perception=doc["perception"], perturb=doc["perturb"],
                        strength=doc["strength"] or 1.0, seed=doc["seed"], frames=doc["frames"], size=tuple(doc["size"]),
                        cache_dir=cache_dir)
        cache: dict[tuple[int, int], tuple[Any, np.ndarray]] = {}
        for j, m in enumerate(methods):
            for row, kind in ((1, "success"), (2, "failure")):
                a = fig.add_subplot(gs[row, j])
                a.set_axis_off()
                key = ex[m][kind]
                if key is None:
                    a.set_title(f"{m}: no {kind} run", fontsize=9)
                    continue
                if key not in cache:
                    sc, rgbs = render(cfg, *key)
                    cache[key] = (sc, rgbs[-1])
                sc, rgb = cache[key]
                r = _run_entry(doc, m, *key)
                a.imshow(overlay(rgb, sc.safe_mask, sc.obstacle_boundary, r["touchdown_px"]))
                what = ("no landing" if not r["land"] else
                        f"{'safe' if r['safe'] else 'UNSAFE'}, MOD {_fmt(r['mod_px'])} px")
                a.set_title(f"{m} {kind}: #{key[0]} run {key[1]} ({r['family']})\n{what}", fontsize=8)
    fig.suptitle(f"SIL {doc['suite']}: {doc['scenarios']} scenarios x {doc['runs']} runs, perception {doc['perception']}, "
                 f"perturbation {doc['perturb']}  (green: ground-truth safe zone, red: obstacle boundary, ring: touchdown)",
                 fontsize=10)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------------ sweep
def sweep_table(docs: dict[str, dict[str, Any]]) -> str:
    """Succ per method (rows) and perturbation (columns) from {perturbation: document}."""
    kinds = list(docs)
    methods = list(next(iter(docs.values()))["methods"])
    lines = ["| method | " + " | ".join(kinds) + " |", "|---|" + "---|" * len(kinds)]
    for m in methods:
        cells = []
        for k in kinds:
            s = docs[k]["methods"].get(m)
            cells.append("-" if s is None else f"{s['succ']:.3f} ({s['safe']}/{docs[k]['scenarios']})")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sweep_figure(docs: dict[str, dict[str, Any]], out: str | Path) -> Path:
    """Grouped bars: Succ per perturbation, one bar per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = list(docs)
    methods = list(next(iter(docs.values()))["methods"])
    fig, ax = plt.subplots(figsize=(1.6 * len(kinds) + 3, 3.6), dpi=100)
    w = 0.8 / len(methods)
    for j, m in enumerate(methods):
        vals = [docs[k]["methods"].get(m, {}).get("succ", 0) for k in kinds]
        ax.bar(np.arange(len(kinds)) + (j - (len(methods) - 1) / 2) * w, vals, w, color=_COLORS.get(m, "#777"), label=m)
    ax.set_xticks(np.arange(len(kinds)), kinds)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("Succ")
    d0 = next(iter(docs.values()))
    ax.set_title(f"Succ under perturbations ({d0['scenarios']} scenarios x {d0['runs']} runs, perception {d0['perception']})")
    ax.legend(fontsize=8, ncols=len(methods))
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------------ blame
def blame(model_doc: dict[str, Any], gt_doc: dict[str, Any], method: str = "neurosymland") -> list[dict[str, Any]]:
    """Each scenario `method` fails on with the model: blamed on perception when the same method is
    safe on it with ground-truth segmentation, on reasoning (rules, ranking) when it fails there too.

    Returns [{"index", "family", "blame": "perception" | "reasoning", "model_safe_runs", "gt_safe_runs"}].
    Scenarios missing from the gt run are reported with blame "unknown".
    """
    gt = {s["index"]: s for s in gt_doc["per_scenario"]}
    out = []
    for s in model_doc["per_scenario"]:
        if s["safe"].get(method, True):
            continue
        g = gt.get(s["index"])
        m_safe = sum(r["safe"] for r in s["runs"][method])
        if g is None or method not in g["safe"]:
            out.append({"index": s["index"], "family": s["family"], "blame": "unknown", "model_safe_runs": m_safe,
                        "gt_safe_runs": None})
            continue
        g_safe = sum(r["safe"] for r in g["runs"][method])
        out.append({"index": s["index"], "family": s["family"], "blame": "perception" if g["safe"][method] else "reasoning",
                    "model_safe_runs": m_safe, "gt_safe_runs": g_safe})
    return out


def blame_table(rows: list[dict[str, Any]], runs: int) -> str:
    if not rows:
        return "No failing scenario."
    lines = [f"| scenario | family | safe runs, model (of {runs}) | safe runs, gt (of {runs}) | blame |", "|---|---|---|---|---|"]
    for r in rows:
        g = "-" if r["gt_safe_runs"] is None else r["gt_safe_runs"]
        lines.append(f"| {r['index']} | {r['family']} | {r['model_safe_runs']} | {g} | {r['blame']} |")
    return "\n".join(lines)

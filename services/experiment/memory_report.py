"""The memory part of ``escher reproduce``: score the memory runs, write a section.

``escher reproduce`` runs :func:`.memory_plan.memory_plan` through the real stack into
``out/seed<seed>/<run>/`` (:func:`.cli.reproduce_jobs`); ``memory_report(out, seed)``
computes the metrics and figures from the recordings (and the memory's saved map) alone
and returns ``(markdown, figure names, metrics)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from escher.schemas.messages import JOINTS

from . import memory_score as ms
from .memory_stack import STATE

GOALS = {  # section, metric, label, paper, goal, comparison
    "rows": [
        ("categorisation", "classes", "Fig 8: classes found", "3 clear + 1 uncertain", 4.0, "eq"),
        ("categorisation", "adjusted_rand_index", "Fig 8: adjusted Rand index vs hidden labels", "—", 0.9, "ge"),
        ("categorisation", "purity", "Fig 8: purity", "—", 0.95, "ge"),
        ("recognition", "gestures", "Held-out gestures scored per seed", "—", 20.0, "ge"),
        ("recognition", "accuracy", "Recognition of held-out gestures", "described", 0.95, "ge"),
        ("novelty", "novel_flagged_share", "A kind never trained flagged as novel", "described", 0.9, "ge"),
        ("novelty", "known_flagged_share", "Held-out known gestures flagged as novel", "—", None, None),
        ("novelty", "qe_ratio_novel_over_known", "Quantisation error, novel / known", "—", None, None),
        ("imitation", "correlation_typical_median", "Imitation: reproduced vs typical motion (r)", "described",
         0.9, "ge"),
        ("imitation", "correlation_prototype_median", "Imitation: reproduced vs prototype played (r)", "—", None, None),
        # Gesture to gesture within one held-out run: not the long-term stability of §3.6,
        # which `escher stability` measures (docs/stability), so no goal here.
        ("stability_memory", "after_over_before_median",
         "Held-out tracking, each gesture / the gesture before it (median), with memory", "—", None, None),
        ("stability_none", "after_over_before_median",
         "Held-out tracking, each gesture / the gesture before it (median), without", "—", None, None),
    ],
}
QUICK_GOALS = {("recognition", "gestures"): 8.0}  # quick runs: at least 8 held-out gestures


def _dir(out: Path, seed: int, name: str) -> Path:
    return out / f"seed{seed}" / name


def score_memory(out: Path, seed: int) -> dict:
    """Every memory metric of one seed, from its recordings and saved map."""
    m, state = ms.restore_map(_dir(out, seed, "memory_train") / STATE)
    train = ms.load(_dir(out, seed, "memory_train") / "run.mcap")
    labels = ms.pattern_labels(state, train)
    recall = ms.load_run(_dir(out, seed, "memory_recall") / "run.mcap")
    none = ms.load(_dir(out, seed, "memory_none") / "run.mcap")
    imitation = ms.imitation(recall)
    names = ms.majority(m, labels)
    return {
        "confusion": ms.confusion(recall, names),
        "categorisation": ms.categorisation(m, labels),
        "recognition": ms.recognition(recall, names),
        "novelty": ms.novelty(m, labels, seed),
        "imitation": {k: v for k, v in imitation.items() if k != "rows"},
        "stability_memory": ms.stability(recall.data),
        "stability_none": ms.stability(none),
    }


def memory_report(out: Path, seeds: list[int] | int = 0, quick: bool = False) -> tuple[str, list[str], dict]:
    """The report section (markdown), its figures (written into ``out``, from the first seed)
    and its metrics: median and range over ``seeds``, and each seed's own under ``per_seed``."""
    from .report import ROW_MET, Row, _fmt, aggregate

    seeds = [seeds] if isinstance(seeds, int) else list(seeds)
    per_seed = [score_memory(out, s) for s in seeds]
    confusions = [p.pop("confusion") for p in per_seed]
    total = _sum_confusions(confusions)
    summary = aggregate(per_seed)
    names = figures(out, seeds[0], confusions[0])
    verdict = "met (quick: indicative)" if quick else "met"
    lines = ["## Sensorimotor memory (§4, Fig 8)", "",
             f"{len(seeds)} seed(s){', quick runs' if quick else ''}: per seed, a training run (memory learning), "
             "then held-out gestures with the map read-only and reproduction on, and the same without the memory. "
             "Labels come from the plant's ground truth, never from the memory. Median over seeds [range].", "",
             f"| figure | paper | goal | escher | {verdict} |", "|---|---|---|---|---|"]
    for section, name, label, paper, goal, cmp in GOALS["rows"]:
        stat = summary.get(section, {}).get(name)
        if stat is None:
            continue
        goal = QUICK_GOALS.get((section, name), goal) if quick else goal
        row = Row(section, name, label, paper, goal, cmp)
        spread = f" [{_fmt(stat['min'])}–{_fmt(stat['max'])}]" if stat["seeds"] > 1 else ""
        goal_text = "—" if goal is None else ROW_MET[cmp or ""] + _fmt(goal)
        lines.append(f"| {label} | {paper} | {goal_text} | {_fmt(stat['median'])}{spread} | {row.met(stat)} |")
    c, im = summary["categorisation"], summary["imitation"]
    lines += ["", f"Training gestures per seed: {_fmt(c['patterns']['median'])} [{_fmt(c['patterns']['min'])}–"
              f"{_fmt(c['patterns']['max'])}]; reproductions played per seed: {_fmt(im['reproductions']['median'])}. "
              f"Figures from seed {seeds[0]}.", ""]
    lines += ["Long-term stability (§3.6: tracking a repertoire again after a long discontinuity, with the "
              "memory and without it, against the goal of ≤ 1.1 with it and ≥ 1.3 without) is a separate "
              "experiment, `escher stability`: see docs/stability/README.md for its runs and verdict.", ""]
    lines += _confusion_table(total, len(seeds))
    lines += [f"![{n}]({n})" for n in names]
    return "\n".join(lines) + "\n", names, {"summary": summary, "per_seed": per_seed, "seeds": seeds,
                                             "confusion": total, "confusion_per_seed": confusions}


def _sum_confusions(confusions: list[dict[str, dict[str, int]]]) -> dict[str, dict[str, int]]:
    total: dict[str, dict[str, int]] = {}
    for conf in confusions:
        for truth, row in conf.items():
            for found, n in row.items():
                total.setdefault(truth, {})[found] = total.get(truth, {}).get(found, 0) + n
    return total


def _confusion_table(total: dict[str, dict[str, int]], seeds: int) -> list[str]:
    """The held-out gestures' confusion matrix (all seeds together) as a markdown table."""
    if not total:
        return []
    truths = sorted(total)
    found = sorted({f for row in total.values() for f in row}, key=lambda f: (f not in truths, f == "none", f))
    lines = [f"Recognition of the held-out gestures, {seeds} seed(s) together: hidden kind (rows) against "
             "the class it was recognised as, named by its training majority (columns; *none*: no class).", "",
             "| hidden kind | " + " | ".join(found) + " |", "|---|" + "---|" * len(found)]
    lines += [f"| {t} | " + " | ".join(str(total[t].get(f, 0)) for f in found) + " |" for t in truths]
    return lines + [""]


def figures(out: Path, seed: int, confusion: dict[str, dict[str, int]] | None = None) -> list[str]:
    """Fig 8 (U-matrix with the classes found and the hidden labels, beside the held-out
    gestures' confusion matrix) and the imitation figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m, state = ms.restore_map(_dir(out, seed, "memory_train") / STATE)
    train = ms.load(_dir(out, seed, "memory_train") / "run.mcap")
    labels = ms.pattern_labels(state, train)
    fig, (ax, cax) = plt.subplots(1, 2, figsize=(10.5, 5), gridspec_kw={"width_ratios": [1.1, 1]})
    ax.imshow(m.u_matrix(), cmap="Greys", origin="upper")
    classes = m.unit_class
    for r in range(classes.shape[0]):
        for col in range(classes.shape[1]):
            if col + 1 < classes.shape[1] and classes[r, col] != classes[r, col + 1]:
                ax.plot([col + 0.5, col + 0.5], [r - 0.5, r + 0.5], color="tab:red", lw=2)
            if r + 1 < classes.shape[0] and classes[r, col] != classes[r + 1, col]:
                ax.plot([col - 0.5, col + 0.5], [r + 0.5, r + 0.5], color="tab:red", lw=2)
    marks = {"horizontal": "H", "vertical": "V", "circular": "C", "depth": "D"}
    rng = np.random.default_rng(0)
    for (r, col), lab in zip(m.winners(m.patterns), labels, strict=True):
        dx, dy = rng.uniform(-0.3, 0.3, 2)
        ax.text(col + dx, r + dy, marks.get(lab, "?"), color="tab:blue", fontsize=8, ha="center", va="center")
    ax.set_title("Fig 8: U-matrix (dark = boundary), classes found (red lines);\nletters: each training gesture's "
                 "hidden kind (H horizontal, V vertical,\nC circular, D in depth) at its winning unit", fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    _confusion_axes(cax, confusion or {}, seed)
    names = [_save(fig, out / "fig8_umatrix.png")]

    recall = ms.load_run(_dir(out, seed, "memory_recall") / "run.mcap")
    data = recall.data
    shown = sorted(recall.prototypes)[:3]
    if shown:
        fig, axes = plt.subplots(1, len(shown), figsize=(4 * len(shown), 3.2), squeeze=False)
        for ax, frame in zip(axes[0], shown, strict=True):
            length = len(recall.prototypes[frame][0].values)
            cat = next((c for c in recall.categories if c.frame < frame and c.reproduce
                        and frame - c.frame <= 60), None)
            start = max(0, (cat.frame if cat else frame) - length - 10)
            end = min(data.frames - 1, frame + length + 10)
            t = data.t[start:end + 1]
            for j, colour in zip(JOINTS[1:], ("tab:green", "tab:blue", "tab:orange"), strict=True):
                ax.plot(t, np.degrees(data.q[j][start:end + 1] - data.q[j][start]), color=colour, label=j)
            shown_label = [i for i in range(start, end + 1) if data.label[i]]
            if shown_label:
                ax.axvspan(data.t[shown_label[0]], data.t[shown_label[-1]], color="0.9", label="stimulus shown")
            ax.axvspan(data.t[frame], data.t[min(frame + length, data.frames - 1)], color="tab:red", alpha=0.1,
                       label="reproduction")
            ax.set_title(f"{data.label[cat.frame] if cat else '?'} → class {recall.prototypes[frame][0].class_id}")
            ax.set_xlabel("time (s)")
        axes[0][0].set_ylabel("joint angle from start (deg)")
        axes[0][0].legend(fontsize=7)
        fig.suptitle("Imitation: tracking the stimulus (grey), then the memory's reproduction (red)")
        names.append(_save(fig, out / "memory_imitation.png"))
    return names


def _confusion_axes(ax, confusion: dict[str, dict[str, int]], seed: int) -> None:
    truths = sorted(confusion)
    found = sorted({f for row in confusion.values() for f in row}, key=lambda f: (f not in truths, f == "none", f))
    table = np.array([[confusion[t].get(f, 0) for f in found] for t in truths]) if truths else np.zeros((0, 0))
    if table.size:
        ax.imshow(table, cmap="Blues")
        for (i, j), n in np.ndenumerate(table):
            ax.text(j, i, str(n), ha="center", va="center", color="white" if n > table.max() / 2 else "black")
    ax.set_xticks(range(len(found)), found, rotation=30, ha="right")
    ax.set_yticks(range(len(truths)), truths)
    ax.set_xlabel("recognised as (class named by its training majority)")
    ax.set_ylabel("hidden kind")
    ax.set_title(f"Held-out gestures of seed {seed}: confusion matrix")


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name

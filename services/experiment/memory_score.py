"""Scoring the memory runs from their recordings (and the memory's saved map).

The hidden gesture labels come from the plant's ground truth (``GroundTruth.label``),
read here and nowhere in the memory. Each pattern the memory remembered carries the
frames of its gesture, so its label is the truth's label at its last frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import comb
from pathlib import Path
from typing import Any

import numpy as np

from escher.schemas.codec import decode_any
from escher.schemas.messages import JOINTS, Category, Prototype
from escher.services.memory.core import load_state, saved_params
from escher.services.memory.som import SensorimotorMap
from escher.services.recorder.read import Report, read_messages

from .score import RunData, load

ACQUIRE_S = 0.3  # re-acquisition after a discontinuity, left out of the tracking error


@dataclass
class MemoryRunData:
    data: RunData
    categories: list[Category]
    prototypes: dict[int, list[Prototype]]  # stamped frame -> one per joint


def load_run(path: Path) -> MemoryRunData:
    """A memory run's per-frame series, categories and prototypes."""
    report = Report(Path(path))
    cats: list[Category] = []
    protos: dict[int, list[Prototype]] = {}
    for rec in read_messages(Path(path), report):
        if "/memory/" not in rec.key:
            continue
        m = decode_any(rec.payload)
        if isinstance(m, Category):
            cats.append(m)
        elif isinstance(m, Prototype):
            protos.setdefault(m.frame, []).append(m)
    return MemoryRunData(load(path), sorted(cats, key=lambda c: c.gesture), protos)


def restore_map(state_path: Path) -> tuple[SensorimotorMap, dict]:
    """The saved map, exactly as the memory left it, and the state's arrays."""
    state = load_state(state_path)
    params = saved_params(state["meta"]["params"])  # type: ignore[index]
    m = SensorimotorMap(params.spec().length, params.som)
    m.load({k: state[k] for k in ("weights", "patterns", "unit_class", "counters")})  # type: ignore[misc]
    return m, state


def adjusted_rand_index(a: list, b: list) -> float:
    """Hubert & Arabie's adjusted Rand index of two labellings (1: identical partitions)."""
    if len(a) < 2:
        return math.nan
    ai = {x: i for i, x in enumerate(dict.fromkeys(a))}
    bi = {x: i for i, x in enumerate(dict.fromkeys(b))}
    table = np.zeros((len(ai), len(bi)), int)
    for x, y in zip(a, b, strict=True):
        table[ai[x], bi[y]] += 1
    index = sum(comb(int(v), 2) for v in table.ravel())
    ra = sum(comb(int(v), 2) for v in table.sum(1))
    rb = sum(comb(int(v), 2) for v in table.sum(0))
    expected = ra * rb / comb(len(a), 2)
    top = (ra + rb) / 2 - expected
    return float((index - expected) / top) if top else 1.0


def purity(found: list, truth: list) -> float:
    """Share of items whose class's majority label is their own."""
    total = 0
    for c in set(found):
        labels = [t for f, t in zip(found, truth, strict=True) if f == c]
        total += max(labels.count(x) for x in set(labels))
    return total / len(found) if found else math.nan


def pattern_labels(state: dict, train: RunData) -> list[str]:
    spans = state["meta"]["spans"]
    return [train.label[end] or "?" for _, end in spans]


def categorisation(m: SensorimotorMap, labels: list[str]) -> dict[str, float]:
    found = [int(c) for c in m.pattern_classes()]
    return {"patterns": float(len(found)), "classes": float(len(m.classes)),
            "purity": purity(found, labels), "adjusted_rand_index": adjusted_rand_index(found, labels),
            "unassigned_share": float(np.mean([c < 0 for c in found])) if found else math.nan,
            "quantisation_error": m.quantisation_error(m.patterns),
            "topographic_error": m.topographic_error()}


def majority(m: SensorimotorMap, labels: list[str]) -> dict[int, str]:
    found = m.pattern_classes()
    out = {}
    for c in m.classes:
        mine = [lab for lab, f in zip(labels, found, strict=True) if f == c]
        if mine:
            out[c] = max(sorted(set(mine)), key=mine.count)
    return out


def recognition(run: MemoryRunData, names: dict[int, str]) -> dict[str, float]:
    """Recognised class (named by the training majority) against the truth, per held-out gesture."""
    right = [names.get(c.class_id) == run.data.label[c.frame] for c in run.categories if c.class_id is not None]
    cats = run.categories
    return {"gestures": float(len(cats)),
            "accuracy": float(np.sum(right) / len(cats)) if cats else math.nan,
            "recognised_share": float(len(right) / len(cats)) if cats else math.nan,
            "reproduced_share": float(np.mean([c.reproduce for c in cats])) if cats else math.nan,
            "qe_known_median": float(np.median([c.quantisation_error for c in cats])) if cats else math.nan,
            "membership_median": float(np.median([c.membership for c in cats])) if cats else math.nan}


def confusion(run: MemoryRunData, names: dict[int, str]) -> dict[str, dict[str, int]]:
    """Per hidden label of a held-out gesture, how often it was recognised as each class
    (named by its training majority; ``none``: no class)."""
    out: dict[str, dict[str, int]] = {}
    for c in run.categories:
        truth = run.data.label[c.frame] or "?"
        found = names.get(c.class_id, f"class {c.class_id}") if c.class_id is not None else "none"
        row = out.setdefault(truth, {})
        row[found] = row.get(found, 0) + 1
    return out


def novelty(m: SensorimotorMap, labels: list[str], seed: int = 0) -> dict[str, float]:
    """Quantisation error of a never-seen kind against known ones: per kind, a map with the
    same schedule learns the other kinds' patterns; the left-out kind is novel to it. Also
    the share of the left-out kind's patterns the map flags as novel, and of held-out
    patterns of the kinds it knows (false alarms)."""
    ratios, novel_qe, known_qe, flagged, false_alarms = [], [], [], [], []
    data, arr = m.patterns, np.array(labels)
    for kind in sorted(set(labels)):
        others = data[arr != kind]
        held = len(others) // 5
        if held < 1 or not (arr == kind).any():
            continue
        fresh = SensorimotorMap(data.shape[1], m.params.model_copy(update={"seed": seed}))
        for x in others[:-held]:
            fresh.learn(x)
        q_known = fresh.quantisation_error(others[-held:])
        q_novel = fresh.quantisation_error(data[arr == kind])
        flagged += [fresh.identify(x).novel for x in data[arr == kind]]
        false_alarms += [fresh.identify(x).novel for x in others[-held:]]
        novel_qe.append(q_novel)
        known_qe.append(q_known)
        ratios.append(q_novel / q_known)
    return {"qe_novel_median": float(np.median(novel_qe)) if novel_qe else math.nan,
            "qe_known_median": float(np.median(known_qe)) if known_qe else math.nan,
            "qe_ratio_novel_over_known": float(np.median(ratios)) if ratios else math.nan,
            "novel_flagged_share": float(np.mean(flagged)) if flagged else math.nan,
            "known_flagged_share": float(np.mean(false_alarms)) if false_alarms else math.nan}


def _segments(data: RunData) -> list[tuple[int, int, str]]:
    out, k = [], 0
    while k < data.frames:
        lab = data.label[k]
        if lab is None:
            k += 1
            continue
        end = k
        while end + 1 < data.frames and data.label[end + 1] == lab:
            end += 1
        out.append((k, end, lab))
        k = end + 1
    return out


def _displacement(data: RunData, a: int, b: int, n: int) -> np.ndarray:
    """Joints' true angles over frames a..b, from the first, resampled to n samples, concatenated."""
    rows = []
    for j in JOINTS:
        q = data.q[j][a:b + 1]
        q = q - q[0]
        rows.append(np.interp(np.linspace(0, len(q) - 1, n), np.arange(len(q)), q))
    return np.concatenate(rows)


def imitation(run: MemoryRunData, n: int = 50) -> dict[str, object]:
    """Each reproduction's joint motion against the class's typical motion (its recognised
    gestures' motion in this run) and against the prototype it played."""
    data = run.data
    by_class: dict[int, list[np.ndarray]] = {}
    spans = {end: start for start, end, _ in _segments(data)}
    for c in run.categories:
        start = next((s for e, s in spans.items() if e >= c.frame >= s), None)
        if c.class_id is not None and start is not None:
            by_class.setdefault(c.class_id, []).append(_displacement(data, start, c.frame, n))
    typical = {c: np.mean(v, axis=0) for c, v in by_class.items()}
    rows: list[dict[str, Any]] = []
    for frame, protos in sorted(run.prototypes.items()):
        length = len(protos[0].values)
        a, b = frame + 2, frame + 2 + length  # a command answering frame k shows from frame k+2
        if b >= data.frames or np.isnan(data.q["tilt"][a:b + 1]).any():
            continue
        moved = _displacement(data, a, b, n)
        played = {p.joint: np.concatenate([[0.0], np.cumsum(p.values) / 30]) for p in protos}
        commanded = np.concatenate([np.interp(np.linspace(0, length, n), np.arange(length + 1),
                                              played.get(j, np.zeros(length + 1)))
                                    for j in JOINTS])
        class_id = protos[0].class_id
        rows.append({"frame": frame, "class_id": class_id,
                     "corr_typical": _corr(moved, typical[class_id]) if class_id in typical else math.nan,
                     "corr_prototype": _corr(moved, commanded)})
    corr = [r["corr_typical"] for r in rows if math.isfinite(r["corr_typical"])]
    return {"reproductions": float(len(rows)),
            "correlation_typical_median": float(np.median(corr)) if corr else math.nan,
            "correlation_prototype_median": float(np.median([r["corr_prototype"] for r in rows])) if rows else math.nan,
            "rows": rows}


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1]) if np.std(a) > 0 and np.std(b) > 0 else math.nan


def stability(data: RunData) -> dict[str, float]:
    """Tracking error (RMS px, both eyes) over each gesture after the discontinuity that
    starts it (re-acquisition left out), against the gesture before."""
    per = []
    skip = int(round(ACQUIRE_S / data.period))
    for start, end, _ in _segments(data):
        sq = [np.nansum(data.error[e][start + skip:end + 1] ** 2, axis=1)[data.seen[e][start + skip:end + 1]]
              for e in ("left", "right")]
        both = np.concatenate(sq)
        per.append(float(np.sqrt(np.mean(both))) if both.size else math.nan)
    ratios = [b / a for a, b in zip(per, per[1:], strict=False) if math.isfinite(a) and math.isfinite(b) and a > 0]
    return {"gestures": float(len(per)), "rms_px_median": float(np.nanmedian(per)) if per else math.nan,
            "after_over_before_median": float(np.median(ratios)) if ratios else math.nan,
            "after_over_before_max": float(np.max(ratios)) if ratios else math.nan,
            "last_over_first": float(per[-1] / per[0]) if len(per) > 1 and per[0] > 0 else math.nan}

"""The Kohonen map of sensorimotor patterns, trained at run time, and what is read off it.

MiniSom keeps the codebook (seeded initialisation, best-matching unit, quantisation,
U-matrix, topographic error); the life-long schedule is ours: MiniSom's schedules all
decay towards zero over a fixed ``max_iteration``, which would freeze the map after a
fixed number of gestures. Here, after ``n`` patterns,

    eta(n)   = eta_floor   + (eta0   - eta_floor)   / (1 + n / tau)
    sigma(n) = sigma_floor + (sigma0 - sigma_floor) / (1 + n / tau)

so the map orders itself quickly and stays plastic (a new kind of gesture still finds
room on it) without forgetting what it knows (the floor is small). The learning rate's
floor is 0.1: at 0.05, the quick reproduction's map (68 gestures) split the circular
gestures into two classes; at 0.1, on the eight training runs replayed then (quick seeds 0
to 2, full seeds 0 to 4), every map had the four kinds as its classes, none separated
worse. The live quick run of later controllers split them again at 68 gestures; its
training run is now 240 s long (docs/ARCHITECTURE.md).

Emergent classes are read off the map automatically, by a hierarchical cut of its
prototypes: the codebook vectors of units that won at least one remembered pattern are
clustered by average linkage, and the number of classes is the cut whose classes are
best separated by the silhouette criterion (Rousseeuw 1987), computed on the remembered
patterns (the most recent 600), each in its winning unit's class: the silhouette of a
pattern compares its mean distance to its own class with its mean distance to the
nearest other class, so it rewards what the U-matrix shows, tight regions between
ridges. A cluster holding less than ``min_share``
of the remembered patterns (or fewer than ``min_members``) is no class: its units join the
nearest class, for the criterion and after it. If no cut reaches a silhouette of
``structure`` (0.5: Kaufman & Rousseeuw's least "reasonable structure"; a single kind of
gesture, cut in two, scores 0.35–0.45, four kinds cut in four 0.74–0.83), the map holds
one class. Units that won nothing take the class of the nearest unit that did.
Class numbers are kept stable across re-readings by matching each new cluster to the
old class most of its patterns had. (An earlier cut, at the largest jump in merge
height, found one class on maps that separated four kinds cleanly: the jump criterion
depends on how evenly the kinds are spread, the silhouette does not.)

A new pattern is identified by its quantisation error (distance to its best-matching
unit) and a k-nearest-neighbour membership probability: the share of its ``k`` nearest
remembered patterns that belong to the winning class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from minisom import MiniSom
from pydantic import BaseModel, ConfigDict, Field

CRITERION_PATTERNS = 600  # the most recent patterns the silhouette is computed on


class SomParams(BaseModel):
    """The map's size and schedule, and the recognition parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rows: int = Field(8, ge=2, le=64)
    cols: int = Field(8, ge=2, le=64)
    eta0: float = Field(0.5, gt=0, le=1)
    eta_floor: float = Field(0.1, ge=0, le=1)
    sigma0: float = Field(3.0, gt=0)
    sigma_floor: float = Field(0.7, gt=0)
    tau: float = Field(20.0, gt=0, description="patterns over which the schedule halves towards its floor")
    k: int = Field(7, ge=1, le=100, description="neighbours of the membership vote")
    min_members: int = Field(3, ge=1)
    min_share: float = Field(0.05, ge=0, lt=1, description="a class holds at least this share of the patterns")
    max_classes: int = Field(8, ge=1, le=64)
    structure: float = Field(0.5, ge=-1, le=1, description="least silhouette of a cut into several classes")
    novelty: float = Field(2.0, gt=0, description="novel: quantisation error above this × the members' 90th percentile")
    max_patterns: int = Field(2000, ge=10)
    seed: int = 0


@dataclass(frozen=True)
class Identification:
    """How the map reads one pattern."""

    winner: tuple[int, int]
    quantisation_error: float
    class_id: int | None
    membership: float
    novel: bool


def schedule(n: int, start: float, floor: float, tau: float) -> float:
    """The value of a decaying parameter after ``n`` patterns: towards ``floor``, never zero."""
    return floor + (start - floor) / (1.0 + n / tau)


def average_linkage(points: np.ndarray) -> list[tuple[int, int, float]]:
    """Agglomerative clustering (average linkage): the merges as (a, b, height), in order.

    Cluster ids: 0..n-1 are the points, n+i the i-th merge. O(n³) on the few hundred
    units of a map, which is a few milliseconds.
    """
    n = len(points)
    d = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    size = np.ones(n)
    ids = list(range(n))
    active = np.ones(n, bool)
    merges = []
    for step in range(n - 1):
        masked = np.where(active[:, None] & active[None, :], d, np.inf)
        a, b = np.unravel_index(int(np.argmin(masked)), masked.shape)
        a, b = (a, b) if a < b else (b, a)
        merges.append((ids[a], ids[b], float(masked[a, b])))
        new = (d[a] * size[a] + d[b] * size[b]) / (size[a] + size[b])
        d[a, :], d[:, a] = new, new
        d[a, a] = np.inf
        active[b] = False
        size[a] += size[b]
        ids[a] = n + step
    return merges


def partition(merges: list[tuple[int, int, float]], n: int, k: int) -> np.ndarray:
    """Labels (0..k-1, in order of first appearance) of ``n`` points after ``n - k`` merges."""
    parent = list(range(2 * n - 1))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for step, (a, b, _) in enumerate(merges[: n - max(1, k)]):
        parent[find(a)] = n + step
        parent[find(b)] = n + step
    roots = [find(i) for i in range(n)]
    order = {r: i for i, r in enumerate(dict.fromkeys(roots))}
    return np.array([order[r] for r in roots], int)


def silhouette(d: np.ndarray, labels: np.ndarray, weights: np.ndarray) -> float:
    """Mean silhouette of points with multiplicities ``weights`` (a unit standing for the
    patterns it won), from their distance matrix ``d``; -1 for fewer than two classes."""
    classes = np.unique(labels)
    if len(classes) < 2:
        return -1.0
    member = labels[None, :] == classes[:, None]  # (classes, points)
    mass = member @ weights  # patterns per class
    sums = d @ (member * weights).T  # (points, classes): weighted distance sums
    own = np.searchsorted(classes, labels)
    rows = np.arange(len(labels))
    alone = mass[own] - 1 <= 0
    a = sums[rows, own] / np.where(alone, 1.0, mass[own] - 1)  # the point's own copies are at 0
    other = sums / mass
    other[rows, own] = np.inf
    b = other.min(axis=1)
    s = np.where(alone, 0.0, (b - a) / np.maximum(np.maximum(a, b), 1e-12))
    return float(np.sum(s * weights) / np.sum(weights))


def cut(points: np.ndarray, patterns: np.ndarray, owner: np.ndarray, max_classes: int,
        min_size: float, structure: float) -> np.ndarray:
    """Class labels of ``points`` (the codebook vectors of the units that won ``patterns``;
    ``owner[i]`` is the unit of pattern ``i``): the average-linkage cut of the units whose
    classes give the patterns the best silhouette, clusters of fewer than ``min_size``
    patterns joined to the nearest unit's class; one class if no cut reaches ``structure``."""
    n = len(points)
    if n <= 2:
        return np.zeros(n, int)
    weights = np.bincount(owner, minlength=n).astype(float)
    d = _distances(points)
    dp = _distances(patterns)
    merges = average_linkage(points)
    best, best_s = np.zeros(n, int), structure
    seen: set[tuple[int, ...]] = set()
    for k in range(2, n):
        raw = partition(merges, n, k)
        big = np.bincount(raw, weights=weights) >= min_size
        if not 2 <= big.sum() <= max_classes:
            continue
        labels = raw.copy()
        keep = big[raw]
        for i in np.flatnonzero(~keep):  # a light cluster's units join the nearest kept unit
            labels[i] = raw[np.flatnonzero(keep)[np.argmin(d[i, keep])]]
        key = tuple(partition_key(labels))
        if key in seen:
            continue
        seen.add(key)
        score = silhouette(dp, labels[owner], np.ones(len(owner)))
        if score > best_s + 1e-12:
            best, best_s = labels, score
    return np.array(partition_key(best), int)


def _distances(x: np.ndarray) -> np.ndarray:
    sq = (x ** 2).sum(1)
    distances: np.ndarray = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2 * x @ x.T, 0.0))
    return distances


def partition_key(labels: np.ndarray) -> list[int]:
    """The labels renumbered in order of first appearance (equal partitions, equal keys)."""
    order: dict[int, int] = {}
    return [order.setdefault(int(c), len(order)) for c in labels]


class SensorimotorMap:
    """A self-organising map of patterns with remembered, class-labelled patterns."""

    def __init__(self, length: int, params: SomParams | None = None) -> None:
        self.params = p = params or SomParams()
        self.length = length
        self.som = MiniSom(p.rows, p.cols, length, sigma=p.sigma0, learning_rate=p.eta0,
                           neighborhood_function="gaussian", random_seed=p.seed)
        self.updates = 0
        self.patterns = np.zeros((0, length))
        self.unit_class = np.full((p.rows, p.cols), -1, int)  # -1: no class
        self._next_class = 0
        self._novelty = math.inf
        self._classes_of: tuple[int, np.ndarray] | None = None  # pattern_classes, and of which version
        self._version = 0  # bumped by whatever changes the map, its patterns or its classes

    # ---- learn --------------------------------------------------------------------
    @property
    def weights(self) -> np.ndarray:
        weights: np.ndarray = self.som.get_weights()
        return weights

    def rates(self) -> tuple[float, float]:
        """(learning rate, neighbourhood radius) the next update will use."""
        p = self.params
        return (schedule(self.updates, p.eta0, p.eta_floor, p.tau),
                schedule(self.updates, p.sigma0, p.sigma_floor, p.tau))

    def learn(self, x: np.ndarray) -> None:
        """One online Kohonen step towards ``x``, remember ``x``, and re-read the classes."""
        x = self._check(x)
        eta, sigma = self.rates()
        win = self.som.winner(x)
        g = self.som.neighborhood(win, sigma) * eta
        w = self.som.get_weights()
        w += g[..., None] * (x - w)
        self._version += 1
        self.updates += 1
        self.patterns = np.vstack([self.patterns, x])[-self.params.max_patterns:]
        self.extract_classes()

    def remember(self, x: np.ndarray) -> None:
        """Keep ``x`` among the labelled patterns without moving the map (read-only learning)."""
        self.patterns = np.vstack([self.patterns, self._check(x)])[-self.params.max_patterns:]
        self._version += 1

    def _check(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float).ravel()
        if x.shape != (self.length,) or not np.all(np.isfinite(x)):
            raise ValueError(f"a pattern must be {self.length} finite floats, got shape {x.shape}")
        return x

    # ---- read ---------------------------------------------------------------------
    def winners(self, data: np.ndarray) -> np.ndarray:
        """Best-matching unit (row, col) of each row of ``data``."""
        if len(data) == 0:
            return np.zeros((0, 2), int)
        w = self.weights.reshape(-1, self.length)
        d = ((data[:, None, :] - w[None, :, :]) ** 2).sum(-1)
        flat = np.argmin(d, axis=1)
        return np.stack(np.unravel_index(flat, self.weights.shape[:2]), axis=1)

    def quantisation_error(self, data: np.ndarray) -> float:
        """Mean distance of patterns to their best-matching units (MiniSom's definition)."""
        return float(self.som.quantization_error(np.atleast_2d(data)))

    def u_matrix(self) -> np.ndarray:
        """Kraaijveld, Mao & Jain's U-matrix: each unit's mean distance to its neighbours (scaled to 1)."""
        u: np.ndarray = self.som.distance_map(scaling="mean")
        return u

    def pattern_classes(self) -> np.ndarray:
        """The class of each remembered pattern (-1: unassigned), through its winning unit
        (kept until the map, its patterns or its classes change: a recognition reads it)."""
        key = self._version
        if self._classes_of is None or self._classes_of[0] != key:
            win = self.winners(self.patterns)
            classes = self.unit_class[win[:, 0], win[:, 1]] if len(win) else np.zeros(0, int)
            self._classes_of = (key, classes)
        return self._classes_of[1]

    def extract_classes(self) -> None:
        """Re-read the emergent classes from the codebook (see the module docstring)."""
        p = self.params
        win = self.winners(self.patterns)
        flat = win[:, 0] * p.cols + win[:, 1]
        hit, counts = np.unique(flat, return_counts=True)
        old = self.pattern_classes_from(flat)
        units = np.full(p.rows * p.cols, -1, int)
        if len(hit) >= 1:
            codebook = self.weights.reshape(-1, self.length)
            min_size = max(p.min_members, p.min_share * len(self.patterns))
            recent = slice(-CRITERION_PATTERNS, None)  # the criterion's cost is quadratic in them
            labels = cut(codebook[hit], self.patterns[recent], np.searchsorted(hit, flat[recent]),
                         p.max_classes, min_size, p.structure)
            members = np.bincount(labels, weights=counts)
            taken: set[int] = set()
            for c in np.argsort(-members, kind="stable"):
                if members[c] < min_size:
                    continue
                mine = np.isin(flat, hit[labels == c])
                votes = old[mine][old[mine] >= 0]
                ids, n = np.unique(votes, return_counts=True) if votes.size else (np.zeros(0, int), [])
                new_id = next((int(i) for i in ids[np.argsort(-np.asarray(n), kind="stable")] if int(i) not in taken),
                              None)
                if new_id is None:
                    new_id, self._next_class = self._next_class, self._next_class + 1
                taken.add(new_id)
                units[hit[labels == c]] = new_id
            assigned = units[hit] >= 0
            if assigned.any():
                codebook_hit = codebook[hit[assigned]]
                for u in np.flatnonzero(units < 0):
                    if u in hit:
                        continue
                    nearest = np.argmin(((codebook_hit - codebook[u]) ** 2).sum(-1))
                    units[u] = units[hit[assigned][nearest]]
        self.unit_class = units.reshape(p.rows, p.cols)
        self._version += 1
        self._novelty = self._threshold(win)

    def _errors(self, win: np.ndarray) -> np.ndarray:
        errors: np.ndarray = np.linalg.norm(self.patterns - self.weights[win[:, 0], win[:, 1]], axis=1)
        return errors

    def _threshold(self, win: np.ndarray) -> float:
        if len(self.patterns) < max(10, self.params.k):
            return math.inf
        return float(self.params.novelty * np.quantile(self._errors(win), 0.9))

    def pattern_classes_from(self, flat: np.ndarray) -> np.ndarray:
        return self.unit_class.ravel()[flat] if len(flat) else np.zeros(0, int)

    @property
    def classes(self) -> list[int]:
        return sorted(int(c) for c in np.unique(self.unit_class) if c >= 0)

    def members(self, class_id: int) -> np.ndarray:
        """Indices of the remembered patterns that belong to ``class_id``."""
        return np.flatnonzero(self.pattern_classes() == class_id)

    def identify(self, x: np.ndarray) -> Identification:
        """Winner, quantisation error, class and k-NN membership of ``x`` (the map is not changed)."""
        x = self._check(x)
        r, c = (int(v) for v in self.som.winner(x))
        qe = float(np.linalg.norm(x - self.weights[r, c]))
        class_id: int | None = int(self.unit_class[r, c]) if self.unit_class[r, c] >= 0 else None
        membership = 0.0
        classes = self.pattern_classes()
        if class_id is not None and len(self.patterns):
            d = np.linalg.norm(self.patterns - x, axis=1)
            nearest = np.argsort(d, kind="stable")[: self.params.k]
            membership = float(np.mean(classes[nearest] == class_id))
        novel = qe > self.novelty_threshold()
        return Identification((r, c), qe, class_id, membership, novel)

    def novelty_threshold(self) -> float:
        """Quantisation error above which a pattern is novel: ``novelty`` × the 90th percentile
        of the remembered patterns' errors (infinite until enough are known); kept current
        by every re-reading of the classes."""
        return self._novelty

    def topographic_error(self) -> float:
        return float(self.som.topographic_error(self.patterns)) if len(self.patterns) > 1 else math.nan

    # ---- state --------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        return {"weights": self.weights.copy(), "patterns": self.patterns.copy(),
                "unit_class": self.unit_class.copy(),
                "counters": np.array([self.updates, self._next_class])}

    def load(self, state: dict[str, np.ndarray]) -> None:
        w = state["weights"]
        if w.shape != self.weights.shape:
            raise ValueError(f"saved map is {w.shape}, this one is {self.weights.shape}")
        self.som.get_weights()[...] = w
        self.patterns = np.asarray(state["patterns"], float).reshape(-1, self.length)
        self.unit_class = np.asarray(state["unit_class"], int)
        self._version += 1
        self.updates, self._next_class = (int(v) for v in state["counters"])
        self._novelty = self._threshold(self.winners(self.patterns))

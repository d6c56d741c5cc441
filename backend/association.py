"""Tree data association: which map landmark each observed tree is, and when a new tree is real.

Per keyframe (pure: no I/O, no gtsam):
1. place each observation in the world with the pose estimate, p = t + R(yaw) z, with its
   Jacobian H_p w.r.t. the pose and its measurement covariance mapped into the world;
2. candidates: a cKDTree on landmark positions, searched around each placed observation with a
   radius that contains the Mahalanobis gate;
3. individual gate on the innovation nu = p - l: d^2 = nu^T S^-1 nu < chi2(2 dof, p) with
   S = H_p P H_p^T + P_l + J_z R J_z^T;
4. joint compatibility branch and bound (JCBB, Neira & Tardos 2001) over the gated candidates:
   the hypothesis with most pairings whose stacked innovation passes chi2(2k dof, p), with the
   pose covariance shared by all pairings (map landmarks are taken as mutually uncorrelated);
5. unmatched observations that no landmark could explain feed tentative tracks; a track seen
   `confirm_sightings` times within `confirm_window` keyframes becomes a new landmark. Its
   sightings are gated on their measurement noise and the pose's drift since the track began
   (`record_motion`), not on the pose's absolute uncertainty: without GNSS that grows to metres,
   and the point where a wall reflects, which slides along the wall as the vehicle drives, then
   passed for a tree (K2Pi city, 5 minutes: association 80 -> 95 %).

Why innovations in the world frame and not in (bearing, range): they are exactly linear in the
pose translation. With a 1 m pose error against 5 cm range noise, the second-order terms of a
(bearing, range) linearisation (~ error^2 / range, tens of centimetres at 5 m) made the true joint
hypothesis fail its chi2 test. To first order both give the same d^2; only yaw is linearised here.

Orchard rows repeat every tree spacing, so a pose error of half a spacing makes nearest-neighbour
association pick the neighbouring tree for every observation. JCBB asks that all pairings be
explained by one pose error, so gaps, row ends and planting jitter break the tie; when two joint
hypotheses still fit equally well, the observations they disagree on are left unmatched.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum
from functools import lru_cache
from itertools import pairwise

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from radarslam.types import LandmarkObservations, frame_rotation

MEASUREMENT_DOF = 2  # a tree position in the plane
POSE_DOF = 3
MAX_SEEDS = 8  # greedy completions JCBB starts from (alternative candidates of ambiguous trees)
NO_TREE = -1  # true_tree_of: the observation matches no true tree (clutter)


class AssociationMethod(StrEnum):
    JCBB = "jcbb"  # joint compatibility branch and bound
    NEAREST_NEIGHBOUR = "nearest_neighbour"  # individually nearest in Mahalanobis distance


@dataclass(frozen=True)
class AssociationParams:
    method: AssociationMethod = AssociationMethod.JCBB
    gate_probability: float = 0.99  # chi-square probability of the individual and joint gates
    node_budget: int = 5_000  # JCBB nodes (~0.1 ms each) before keeping the greedy start
    # A second joint hypothesis with as many pairings whose d^2 is within this many times the
    # joint gate's slack (chi2_p(2k) - 2k) of the best one makes the pairings they disagree on
    # ambiguous; 0 keeps the lower d^2 whatever the margin.
    tie_scale: float = 1.0
    max_search_radius: float = 15.0  # m: caps the kd-tree search when the pose is very uncertain
    confirm_sightings: int = 3  # sightings that turn a tentative track into a landmark ...
    confirm_window: int = 5  # ... within this many consecutive keyframes


@dataclass(frozen=True)
class LandmarkMap:
    """The current landmarks: ids [m], world positions [m, 2], covariances [m, 2, 2]."""

    ids: np.ndarray
    xy: np.ndarray
    covariance: np.ndarray

    @classmethod
    def empty(cls) -> LandmarkMap:
        return cls(np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2, 2)))

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class NewLandmark:
    """A confirmed tentative track: fused world position, the covariance of its measurements
    (without the pose's error) and its sightings.

    `sightings` are (keyframe, observation index) pairs, oldest first; the last one is in the
    keyframe that confirmed it.
    """

    xy: np.ndarray
    covariance: np.ndarray
    sightings: tuple[tuple[int, int], ...]


@dataclass
class AssociationResult:
    """Counters: `n_gated` observations had at least one individually compatible landmark,
    `n_ambiguous` had more than one, `n_rejected` were gated but left unmatched, and
    `n_contested` of those were dropped because two joint hypotheses fit equally well."""

    matches: list[tuple[int, int]]  # (observation index, landmark id)
    new_landmarks: list[NewLandmark]
    n_gated: int = 0
    n_ambiguous: int = 0
    n_rejected: int = 0
    n_contested: int = 0
    nodes: int = 0  # JCBB nodes expanded
    budget_exceeded: bool = False  # JCBB stopped early: the best greedy completion or better


@dataclass(frozen=True)
class PlacedObservations:
    """Observations placed in the world from a pose estimate.

    `xy` [n, 2] world positions, `h_pose` [n, 2, 3] their Jacobian w.r.t. (x, y, yaw), and
    `measurement_cov` [n, 2, 2] the (bearing, range) covariance mapped into the world.
    """

    xy: np.ndarray
    h_pose: np.ndarray
    measurement_cov: np.ndarray

    def covariance(self, pose_cov: np.ndarray) -> np.ndarray:
        """World covariance [n, 2, 2] including the pose uncertainty."""
        return _sandwich(self.h_pose, pose_cov) + self.measurement_cov


def place_observations(pose: np.ndarray, obs: LandmarkObservations) -> PlacedObservations:
    """p = t + R(yaw) z: exactly linear in the translation, so only yaw errors linearise."""
    a = pose[2] + obs.bearing
    c, s, r = np.cos(a), np.sin(a), obs.range
    h_pose = np.zeros((len(obs), 2, POSE_DOF))
    h_pose[:, 0, 0] = h_pose[:, 1, 1] = 1.0
    h_pose[:, 0, 2], h_pose[:, 1, 2] = -r * s, r * c
    j_measurement = np.stack([np.column_stack([-r * s, c]), np.column_stack([r * c, s])], axis=1)
    xy = pose[:2] + np.column_stack([r * c, r * s])
    return PlacedObservations(xy, h_pose, _sandwich(j_measurement, obs.covariance))


def _sandwich(j: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """J C J^T for stacks of Jacobians (C shared [d, d] or stacked [n, d, d])."""
    cov = np.broadcast_to(cov, (len(j), *cov.shape[-2:]))
    return np.einsum("nij,njk,nlk->nil", j, cov, j)


@dataclass(frozen=True)
class _Pairs:
    """Individually compatible (observation, map index) pairs.

    Innovation nu = placed observation - landmark, nu ~ N(H delta, A) for a pose error delta, with
    H = d nu / d pose and A = R_world + P_l what the pose does not explain. `b` = H^T A^-1 nu and
    `m` = H^T A^-1 H are what one pairing tells about delta.
    """

    obs: np.ndarray
    landmark: np.ndarray
    d2: np.ndarray  # individual: nu^T (A + H P H^T)^-1 nu
    nu: np.ndarray
    a: np.ndarray
    h: np.ndarray
    b: np.ndarray
    m: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)


def _candidates(
    placed: PlacedObservations,
    pose_cov: np.ndarray,
    landmarks: LandmarkMap,
    gate: float,
    max_radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(observation, map index) pairs whose world distance can pass the Mahalanobis gate.

    d^T (C_obs + C_lm)^-1 d <= gate implies |d|^2 <= gate (lambda_max(C_obs) + lambda_max(C_lm)).
    """
    lm_spread = float(np.max(np.linalg.eigvalsh(landmarks.covariance)))
    obs_spread = np.linalg.eigvalsh(placed.covariance(pose_cov))[:, -1]
    radius = np.minimum(np.sqrt(gate * (obs_spread + lm_spread)), max_radius)
    found = cKDTree(landmarks.xy).query_ball_point(placed.xy, radius)
    i = np.repeat(np.arange(len(placed.xy)), [len(f) for f in found])
    j = np.fromiter((k for f in found for k in f), int, len(i))
    return i, j


def _gated_pairs(
    placed: PlacedObservations,
    pose_cov: np.ndarray,
    landmarks: LandmarkMap,
    params: AssociationParams,
) -> _Pairs:
    gate = _individual_gate(params.gate_probability)
    i, j = _candidates(placed, pose_cov, landmarks, gate, params.max_search_radius)
    nu = placed.xy[i] - landmarks.xy[j]
    a = placed.measurement_cov[i] + landmarks.covariance[j]
    s = a + _sandwich(placed.h_pose[i], pose_cov)
    d2 = np.einsum("ni,ni->n", nu, np.linalg.solve(s, nu[..., None])[..., 0])
    keep = d2 <= gate
    nu, a, h = nu[keep], a[keep], placed.h_pose[i[keep]]
    a_inv = np.linalg.inv(a)
    b = np.einsum("nji,njk,nk->ni", h, a_inv, nu)
    m = np.einsum("nji,njk,nkl->nil", h, a_inv, h)
    return _Pairs(i[keep], j[keep], d2[keep], nu, a, h, b, m)


@lru_cache(maxsize=16)
def _individual_gate(probability: float) -> float:
    """chi2 bound on one pairing's d^2 (scipy's ppf costs ~0.2 ms a call: once per value)."""
    return float(chi2.ppf(probability, MEASUREMENT_DOF))


@lru_cache(maxsize=256)
def _joint_thresholds(probability: float, max_k: int) -> np.ndarray:
    """chi2 bounds on the joint d^2 of k = 0 .. max_k - 1 pairings (read-only)."""
    thresholds = chi2.ppf(probability, MEASUREMENT_DOF * np.maximum(np.arange(max_k), 1))
    thresholds.flags.writeable = False
    return thresholds


def _quadratic_2x2(r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """r^T s^-1 r for stacks of 2-vectors and symmetric 2x2 matrices."""
    det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] ** 2
    num = s[:, 1, 1] * r[:, 0] ** 2 - 2 * s[:, 0, 1] * r[:, 0] * r[:, 1] + s[:, 0, 0] * r[:, 1] ** 2
    return num / det


@dataclass
class _Hypothesis:
    """Pairings (indices into _Pairs), their joint d^2 and the sums B = sum(b), M = sum(m)."""

    pairs: list[int] = field(default_factory=list)
    b: np.ndarray = field(default_factory=lambda: np.zeros(POSE_DOF))
    m: np.ndarray = field(default_factory=lambda: np.zeros((POSE_DOF, POSE_DOF)))
    d2: float = 0.0
    # (P_H, delta_H) once computed: a hypothesis is tried against many candidate pairs
    posterior: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)


class _JointCompatibility:
    """Joint d^2 of hypotheses sharing one pose error, built up one pairing at a time.

    Chain rule of the Gaussian: D^2(H + p) = D^2(H) + d^2(p | H), where d^2(p | H) is the distance
    of p once the pose error is re-estimated from H: delta_H = P_H B, P_H = (I + P M)^-1 P
    (= (P^-1 + M)^-1, but valid for a singular P). This equals nu_H^T S_H^-1 nu_H of the stacked
    innovation with S_H = H P H^T + blockdiag(A), at the cost of a 3x3 solve.
    """

    def __init__(self, pairs: _Pairs, pose_cov: np.ndarray, probability: float):
        self.pairs = pairs
        self.pose_cov = pose_cov
        max_k = len(np.unique(pairs.obs)) + 1
        self.thresholds = _joint_thresholds(probability, max_k)

    def threshold(self, k: int) -> float:
        """chi2 bound on the joint d^2 of k pairings."""
        return float(self.thresholds[k])

    def d2_with(self, h: _Hypothesis, index: np.ndarray) -> np.ndarray:
        """Joint d^2 of h plus each of the pairs `index` (one at a time)."""
        if h.posterior is None:
            p_h = np.linalg.solve(np.eye(POSE_DOF) + self.pose_cov @ h.m, self.pose_cov)
            p_h = 0.5 * (p_h + p_h.T)
            h.posterior = (p_h, p_h @ h.b)
        p_h, delta = h.posterior
        jac = self.pairs.h[index]
        r = self.pairs.nu[index] - jac @ delta
        s = self.pairs.a[index] + _sandwich(jac, p_h)
        return h.d2 + _quadratic_2x2(r, s)

    def extended(self, h: _Hypothesis, p: int, d2: float) -> _Hypothesis:
        return _Hypothesis([*h.pairs, p], h.b + self.pairs.b[p], h.m + self.pairs.m[p], d2)

    def tie_margin(self, k: int, scale: float) -> float:
        """D^2 of k pairings varies this much among consistent hypotheses: the gate's slack."""
        return scale * (self.threshold(k) - MEASUREMENT_DOF * k)


class _BudgetExceeded(Exception):
    pass


class _BranchAndBound:
    """JCBB: depth-first over observations, each paired with one free candidate or left out.

    Observations with fewer candidates go first. The search starts from the best of a few greedy
    completions (each alternative candidate of the first ambiguous observations, completed level by
    level with the nearest jointly compatible candidate), which is also the fallback when the node
    budget runs out. Bound: a branch lives only if its pairings plus the remaining observations that
    still have a free candidate jointly compatible with it, at the loosest threshold any completion
    could have, exceed the best count (so the bound never cuts a better hypothesis).
    Two completions with the best count whose d^2 differ by less than the tie margin make the
    observations they pair differently contested.
    """

    def __init__(self, joint: _JointCompatibility, budget: int, tie_scale: float):
        self.joint, self.budget, self.tie_scale = joint, budget, tie_scale
        pairs = joint.pairs
        order = np.lexsort((pairs.d2, pairs.obs))
        groups = np.split(order, np.flatnonzero(np.diff(pairs.obs[order])) + 1)
        self.levels = sorted((g for g in groups if len(g)), key=lambda g: (len(g), pairs.d2[g[0]]))
        self.order = np.concatenate(self.levels) if self.levels else np.zeros(0, int)
        self.starts = np.cumsum([0, *(len(g) for g in self.levels)])
        self.n_landmarks = int(pairs.landmark.max(initial=-1)) + 1
        self.best = _Hypothesis()
        # observations that two equally good hypotheses pair with different landmarks
        self.contested: set[int] = set()
        self.nodes = 0

    def run(self) -> _Hypothesis:
        """The best hypothesis; raises _BudgetExceeded with `best` holding the best found so far."""
        self._start_from_greedy()
        self._descend(0, _Hypothesis(), np.zeros(self.n_landmarks, bool))
        return self.best

    def _start_from_greedy(self) -> None:
        seeds = [s for g in self.levels if len(g) > 1 for s in g.tolist()][:MAX_SEEDS]
        done = [self._complete(_Hypothesis(), np.zeros(self.n_landmarks, bool))]
        for p in seeds:
            used = np.zeros(self.n_landmarks, bool)
            used[self.joint.pairs.landmark[p]] = True
            d2 = float(self.joint.pairs.d2[p])
            done.append(self._complete(self.joint.extended(_Hypothesis(), p, d2), used))
        most = max(len(h.pairs) for h in done)
        tied = sorted((h for h in done if len(h.pairs) == most), key=lambda h: h.d2)
        self.best = tied[0]
        margin = self.joint.tie_margin(most, self.tie_scale)
        for other in tied[1:]:
            if other.d2 - self.best.d2 < margin:
                self.contested |= _disagreements(self.joint.pairs, other, self.best)

    def _complete(self, h: _Hypothesis, used: np.ndarray) -> _Hypothesis:
        """Greedy: every observation not yet paired takes its nearest compatible free candidate."""
        paired = set(self.joint.pairs.obs[h.pairs].tolist())
        for group in self.levels:
            free = group[~used[self.joint.pairs.landmark[group]]]
            if len(free) == 0 or int(self.joint.pairs.obs[group[0]]) in paired:
                continue
            d2 = self.joint.d2_with(h, free)
            i = int(np.argmin(d2))
            if d2[i] <= self.joint.threshold(len(h.pairs) + 1):
                h = self.joint.extended(h, int(free[i]), float(d2[i]))
                used[self.joint.pairs.landmark[free[i]]] = True
        return h

    def _descend(self, level: int, h: _Hypothesis, used: np.ndarray) -> None:
        self.nodes += 1
        if self.nodes > self.budget:
            raise _BudgetExceeded
        if level == len(self.levels):
            if len(h.pairs) > len(self.best.pairs):
                self.best, self.contested = h, set()
            return
        start = self.starts[level]
        suffix = self.order[start:]
        d2 = self.joint.d2_with(h, suffix)
        free = ~used[self.joint.pairs.landmark[suffix]]
        k = len(h.pairs)
        reachable = free & (d2 <= self.joint.threshold(k + len(self.levels) - level))
        pairable = np.logical_or.reduceat(reachable, self.starts[level:-1] - start)
        if k + int(pairable.sum()) <= len(self.best.pairs):
            return
        here = np.arange(self.starts[level + 1] - start)
        here = here[free[here] & (d2[here] <= self.joint.threshold(k + 1))]
        for i in here[np.argsort(d2[here], kind="stable")]:
            p = int(suffix[i])
            child_used = used.copy()
            child_used[self.joint.pairs.landmark[p]] = True
            self._descend(level + 1, self.joint.extended(h, p, float(d2[i])), child_used)
        if k + int(pairable[1:].sum()) > len(self.best.pairs):
            self._descend(level + 1, h, used)


def _disagreements(pairs: _Pairs, a: _Hypothesis, b: _Hypothesis) -> set[int]:
    """Observations that both hypotheses pair, with different landmarks."""
    in_a = dict(zip(pairs.obs[a.pairs].tolist(), pairs.landmark[a.pairs].tolist(), strict=True))
    in_b = dict(zip(pairs.obs[b.pairs].tolist(), pairs.landmark[b.pairs].tolist(), strict=True))
    return {o for o, lm in in_a.items() if o in in_b and in_b[o] != lm}


def nearest_neighbour(pairs: _Pairs) -> list[int]:
    """Each observation's individually nearest landmark; a landmark claimed twice goes to the
    closer observation. No joint check: the baseline JCBB is measured against."""
    chosen: dict[int, int] = {}
    taken: set[int] = set()
    for p in np.argsort(pairs.d2, kind="stable"):
        o, lm = int(pairs.obs[p]), int(pairs.landmark[p])
        if o not in chosen and lm not in taken:
            chosen[o] = int(p)
            taken.add(lm)
    return list(chosen.values())


def relative_covariance(steps: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """World-frame covariance [3, 3] of the last pose relative to the first, fixed, one.

    `steps` are (pose x, y, yaw in the world, covariance of the motion that reached it in the
    previous pose's frame), the first entry being the fixed pose (its covariance is unused).
    First order: a yaw error at one pose swings every later position about it.
    """
    cov = np.zeros((POSE_DOF, POSE_DOF))
    for (before, _), (after, step_cov) in pairwise(steps):
        f = np.eye(POSE_DOF)
        f[0, 2], f[1, 2] = -(after[1] - before[1]), after[0] - before[0]
        g = frame_rotation(float(before[2]))
        cov = f @ cov @ f.T + g @ step_cov @ g.T
    return cov


@dataclass
class _Tentative:
    """An unconfirmed tree: information-weighted mean of its sightings' world positions, with
    their measurement covariances (the pose's part is added when gating)."""

    information: np.ndarray
    information_xy: np.ndarray
    sightings: list[tuple[int, int]]

    @classmethod
    def start(cls, keyframe: int, index: int, xy: np.ndarray, cov: np.ndarray) -> _Tentative:
        info = np.linalg.inv(cov)
        return cls(info, info @ xy, [(keyframe, index)])

    @property
    def covariance(self) -> np.ndarray:
        return np.linalg.inv(self.information)

    @property
    def xy(self) -> np.ndarray:
        return np.linalg.solve(self.information, self.information_xy)

    @property
    def first_keyframe(self) -> int:
        return self.sightings[0][0]

    def add(self, keyframe: int, index: int, xy: np.ndarray, cov: np.ndarray) -> None:
        info = np.linalg.inv(cov)
        self.information = self.information + info
        self.information_xy = self.information_xy + info @ xy
        self.sightings.append((keyframe, index))


class DataAssociator:
    """Associates each keyframe's tree observations with the map and confirms new trees.

    Keyframe ids must increase; `confirm_window` counts keyframe ids. Call `record_motion` for
    every keyframe, with or without trees, so that tentative tracks are gated on the drift since
    they began; a track whose first keyframe's motion is not recorded is gated on the absolute
    pose covariance instead, which bounds the drift from above.
    """

    def __init__(self, params: AssociationParams | None = None):
        self.params = params or AssociationParams()
        self._tentatives: list[_Tentative] = []
        self._gate = _individual_gate(self.params.gate_probability)
        # (keyframe, pose, step covariance) of the last keyframes, consecutive ids
        self._motion: deque[tuple[int, np.ndarray, np.ndarray]] = deque(
            maxlen=self.params.confirm_window + 1
        )

    def record_motion(self, keyframe: int, pose: np.ndarray, step_cov: np.ndarray | None) -> None:
        """The pose estimate a keyframe's trees are placed with, and the covariance [3, 3] of
        the motion from the previous keyframe in that keyframe's frame; None when the motion
        is unknown (the first keyframe, or a pose reset), which starts the record afresh."""
        if step_cov is None or (self._motion and self._motion[-1][0] != keyframe - 1):
            self._motion.clear()
        cov = np.zeros((POSE_DOF, POSE_DOF)) if step_cov is None else np.asarray(step_cov, float)
        self._motion.append((keyframe, np.asarray(pose, float), cov))

    @property
    def n_tentative(self) -> int:
        return len(self._tentatives)

    def associate(
        self,
        keyframe: int,
        pose: np.ndarray,
        pose_cov: np.ndarray,
        landmarks: LandmarkMap,
        obs: LandmarkObservations,
    ) -> AssociationResult:
        """Matches (observation index, landmark id) and landmarks confirmed at this keyframe."""
        pose, pose_cov = np.asarray(pose, float), np.asarray(pose_cov, float)
        placed = place_observations(pose, obs)
        result, gated = self._match(placed, pose_cov, landmarks)
        free = np.setdiff1d(np.arange(len(obs)), gated)
        result.new_landmarks = self._track(keyframe, placed, pose_cov, free)
        return result

    def _match(
        self, placed: PlacedObservations, pose_cov: np.ndarray, landmarks: LandmarkMap
    ) -> tuple[AssociationResult, np.ndarray]:
        """The association result (without new landmarks) and the gated observation indices."""
        if len(landmarks) == 0 or len(placed.xy) == 0:
            return AssociationResult([], []), np.zeros(0, int)
        pairs = _gated_pairs(placed, pose_cov, landmarks, self.params)
        gated, counts = np.unique(pairs.obs, return_counts=True)
        result = AssociationResult([], [], n_gated=len(gated), n_ambiguous=int(np.sum(counts > 1)))
        chosen = self._choose(pairs, pose_cov, result)
        result.matches = sorted(
            (int(pairs.obs[p]), int(landmarks.ids[pairs.landmark[p]])) for p in chosen
        )
        result.n_rejected = len(gated) - len(result.matches)
        return result, gated

    def _choose(self, pairs: _Pairs, pose_cov: np.ndarray, result: AssociationResult) -> list[int]:
        if self.params.method is AssociationMethod.NEAREST_NEIGHBOUR:
            return nearest_neighbour(pairs)
        joint = _JointCompatibility(pairs, pose_cov, self.params.gate_probability)
        search = _BranchAndBound(joint, self.params.node_budget, self.params.tie_scale)
        try:
            best = search.run()
        except _BudgetExceeded:
            result.budget_exceeded = True
            best = search.best  # the greedy start, or better
        result.nodes = search.nodes
        result.n_contested = len(search.contested)
        return [p for p in best.pairs if int(pairs.obs[p]) not in search.contested]

    def _track(
        self,
        keyframe: int,
        placed: PlacedObservations,
        pose_cov: np.ndarray,
        free: np.ndarray,
    ) -> list[NewLandmark]:
        """Feed observations no landmark explains into tentative tracks; return confirmed ones."""
        window = self.params.confirm_window
        self._tentatives = [t for t in self._tentatives if keyframe - t.first_keyframe < window]
        xy, cov = placed.xy, placed.measurement_cov
        unclaimed = set(free.tolist())
        for t_index, o in self._tentative_pairs(keyframe, placed, pose_cov, free):
            self._tentatives[t_index].add(keyframe, o, xy[o], cov[o])
            unclaimed.discard(o)
        for o in sorted(unclaimed):
            self._tentatives.append(_Tentative.start(keyframe, o, xy[o], cov[o]))
        return self._confirm()

    def _drifts(self, keyframe: int, pose_cov: np.ndarray) -> np.ndarray:
        """[t, 3, 3] covariance of the pose at `keyframe` relative to the one at each tentative's
        first keyframe (world frame); `pose_cov` where that motion is not recorded."""
        recorded = {k: (pose, cov) for k, pose, cov in self._motion}
        by_start: dict[int, np.ndarray] = {}
        for start in {t.first_keyframe for t in self._tentatives}:
            if start in recorded and keyframe in recorded:
                steps = [recorded[k] for k in range(start, keyframe + 1)]
                by_start[start] = relative_covariance(steps)
            else:
                by_start[start] = pose_cov
        return np.array([by_start[t.first_keyframe] for t in self._tentatives])

    def _tentative_pairs(
        self, keyframe: int, placed: PlacedObservations, pose_cov: np.ndarray, free: np.ndarray
    ) -> list[tuple[int, int]]:
        """One-to-one (tentative, observation) pairs inside the gate, nearest first."""
        if not self._tentatives or len(free) == 0:
            return []
        t_xy = np.array([t.xy for t in self._tentatives])
        h = placed.h_pose[free]
        t_cov = np.array([t.covariance for t in self._tentatives])[:, None]
        pose_part = np.einsum("nij,tjk,nlk->tnil", h, self._drifts(keyframe, pose_cov), h)
        d = placed.xy[free][None, :, :] - t_xy[:, None, :]
        s = placed.measurement_cov[free][None] + t_cov + pose_part
        d2 = np.einsum("tni,tni->tn", d, np.linalg.solve(s, d[..., None])[..., 0])
        pairs: list[tuple[int, int]] = []
        used_t: set[int] = set()
        used_o: set[int] = set()
        for flat in np.argsort(d2, axis=None, kind="stable"):
            t_index, k = np.unravel_index(flat, d2.shape)
            if d2[t_index, k] > self._gate:
                break
            if t_index not in used_t and k not in used_o:
                pairs.append((int(t_index), int(free[k])))
                used_t.add(int(t_index))
                used_o.add(int(k))
        return pairs

    def _confirm(self) -> list[NewLandmark]:
        needed = self.params.confirm_sightings
        done = [t for t in self._tentatives if len(t.sightings) >= needed]
        self._tentatives = [t for t in self._tentatives if len(t.sightings) < needed]
        return [NewLandmark(t.xy, t.covariance, tuple(t.sightings)) for t in done]


def true_tree_of(
    points_xy: np.ndarray,
    tree_xy: np.ndarray,
    tolerance: float,
    tree_ids: np.ndarray | None = None,
) -> np.ndarray:
    """Id (default: index) of the true tree nearest each world point, NO_TREE beyond tolerance.

    The caller places each observation in the world with the ground-truth pose. Ids must be
    non-negative.
    """
    ids = np.arange(len(tree_xy)) if tree_ids is None else np.asarray(tree_ids)
    if len(tree_xy) == 0:
        return np.full(len(points_xy), NO_TREE)
    dist, index = cKDTree(tree_xy).query(np.asarray(points_xy).reshape(-1, 2), k=1)
    found = np.isfinite(dist) & (dist <= tolerance)
    return np.where(found, ids[np.minimum(index, len(ids) - 1)], NO_TREE)


@dataclass(frozen=True)
class AssociationPrecision:
    """How consistently map landmarks were fed by single true trees.

    - `precision`: fraction of associations whose true tree is the majority true tree of their
      landmark (the majority is taken over associations with a true tree; clutter associations,
      NO_TREE, are always wrong);
    - `landmark_purity`: fraction of landmarks whose associations all come from one true tree;
    - `split_trees`: true trees that feed more than one landmark (duplicates in the map).
    """

    precision: float
    landmark_purity: float
    n_associations: int
    n_landmarks: int
    split_trees: int


def association_precision(
    landmark_ids: np.ndarray, true_tree_ids: np.ndarray
) -> AssociationPrecision:
    """Scores accepted associations, given per association its landmark id and its true tree id."""
    landmark_ids, true_tree_ids = np.asarray(landmark_ids), np.asarray(true_tree_ids)
    if len(landmark_ids) != len(true_tree_ids):
        raise ValueError("one true tree id is needed per association")
    correct, pure = 0, 0
    landmarks = np.unique(landmark_ids)
    for lm in landmarks:
        trees = true_tree_ids[landmark_ids == lm]
        real = trees[trees != NO_TREE]
        majority = int(np.bincount(real).argmax()) if len(real) else NO_TREE
        correct += int(np.sum(real == majority))
        pure += int(len(real) == len(trees) and np.all(real == majority))
    tree_pairs = np.unique(np.column_stack([landmark_ids, true_tree_ids]), axis=0)
    tree_pairs = tree_pairs[tree_pairs[:, 1] != NO_TREE]
    _, per_tree = np.unique(tree_pairs[:, 1], return_counts=True)
    n = len(landmark_ids)
    return AssociationPrecision(
        precision=correct / n if n else float("nan"),
        landmark_purity=pure / len(landmarks) if len(landmarks) else float("nan"),
        n_associations=n,
        n_landmarks=len(landmarks),
        split_trees=int(np.sum(per_tree > 1)),
    )

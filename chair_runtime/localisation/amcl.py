"""Adaptive Monte Carlo localisation on the laser map (nav2_amcl's algorithm, vectorised numpy).

One filter step, as nav2's ``laserReceived``:

1. Gate: the filter moves only after the odometry changed by |dx| or |dy| > ``update_min_d`` or
   |dyaw| > ``update_min_a`` since the last filter step (the first scan after initialisation is
   always used).
2. Motion: every particle takes a noisy copy of the odometry step (``motion_model``).
3. Sensor: weights ×= the laser model's factor on the likelihood field (``sensor_model``), then
   normalised: 1 + Σ pz³ (``likelihood_field``) or (Π pz)^``likelihood_power``
   (``likelihood_field_prob``); the short/long-run averages of the measurement likelihood
   w_fast / w_slow are tracked (Probabilistic Robotics p. 258).
4. Resample every ``resample_interval`` sensor updates (with ``resample_threshold``: of those,
   only the ones that need it, see below) with KLD-adaptive size (Fox 2001): draw
   until n > (k − 1)/(2ε) · (1 − 2/(9(k−1)) + √(2/(9(k−1)))·z)³ for the k occupied
   0.5 m × 0.5 m × 10° bins, clamped to [min, max] particles. Each draw is a random pose with
   probability max(0, 1 − w_fast/w_slow) (recovery), otherwise a copy of an old particle; copies
   are taken by low-variance (systematic) resampling. The k random poses are the k best, by
   1 + Σ pz³ on the current scan, of k · ``random_pose_candidates`` uniform free-space poses.
5. Estimate: particles clustered by connected occupied bins (26-neighbourhood, yaw wrapping);
   pose = weighted mean of the heaviest cluster, covariance over all particles.

Deliberate differences from nav2, each for a stated reason:

- beams are subsampled among the valid ones (see ``LikelihoodField.endpoints``);
- random poses are scan-consistent (the sensor-resetting idea of Lenser & Veloso 2000, the
  "dual" proposal of Thrun et al.'s Mixture-MCL): nav2 draws them uniformly, which is
  ``random_pose_candidates = 1``. Uniform draws land near the truth too rarely to matter: a
  pose within 0.3 m / 10° of it is about 1 in 2500 in the lab and 1 in 22 000 in the 450 m²
  depot, and 1 + Σ pz³ is flat (a random pose scores ~1.8 against ~9 at the truth), so the few
  that do land get only a few copies. Such a pose is in the top 0.2 % of random poses by its
  score, so the best 1 % of 100 candidates per draw contains it reliably. While tracking, the
  few random poses of the w_fast dither now land near the truth too and join its cluster:
  measured +0.3 cm tracking RMSE in the lab and the depot. (Passing over candidates next to the
  reported cluster removed that, but then, whenever the truth is reported, the injections all
  go to the best place that is not the truth, the lab's 180°-rotated twin, and 2 kidnaps in 12
  took 21 and 27 s to recover instead of at most 6.5 s);
- global localisation: the uniform spread is replaced at the first scan with returns by
  ``max_particles`` scan-consistent random poses (that scan places them, the next weighs them),
  and w_slow / w_fast restart when the filter first converges. Otherwise w_slow starts at the
  uniform cloud's likelihood (~1.8 against ~7 when tracking) and, at α_slow = 0.001, is still
  far below the tracking level minutes later, so w_fast never falls under it and a later kidnap
  is never noticed;
- w_avg is Σ wᵢ·pᵢ with normalised prior weights, the expected likelihood (nav2 divides again
  by the particle count, so its w_fast/w_slow ratio jumps whenever KLD changes the count);
- ``short_beam_skip`` (the chair's 0.5 m, nav2's ``beam_skip_distance``; the rule is not
  nav2's): while tracking a pose the operator gave, a beam that ends that far short of the first
  mapped obstacle along it, seen from the last converged estimate, and in free space, is left
  out of the weights and the recovery averages: something the map does not show stopped it.
  Under the tempered product each such beam lowers the likelihood at the truth by the z_rand
  floor (a factor 9, ^0.3 ≈ 2); ten of them read as a kidnap to w_slow / w_fast, recovery filled
  the cloud with scan-consistent random poses, and one that fitted the boxes better took over
  (measured: generated worlds with 10 boxes the map lacks, 9 of 30 known starts 5–15 m off, said
  converged for up to 27 s). nav2's beam skipping (leave out the beams under 30 % of the
  particles explain) would hide a kidnap's beams as well, and so would this rule: so it holds
  only until the estimate is first lost (a kidnap into the lab's near-twin, whose kept beams
  fitted, was tracked 5 m off for 41 s), never while rivals are open (after a global start or a
  recovery only the scans can tell places apart), and not when fewer than a third of the beams
  would be left. A beam that ends beyond a mapped obstacle always weighs (nothing unmapped
  carries a beam through a wall; the lab's table, which the lasers see under, shows a few such
  beams in almost every scan, so they cannot be a sign of a kidnap either);
- copies use the low-variance sampler instead of amcl's multinomial one;
- selective resampling (``resample_threshold`` > 0; off by default, as nav2 resamples at every
  ``resample_interval``): resample only when the effective sample size 1 / Σ wᵢ² has fallen
  below that share of the particles (Doucet et al. 2000; gmapping's ``resampleThreshold`` 0.5),
  or when recovery asks for random poses (w_fast < w_slow: those are drawn at resampling). Each
  resample is a random draw that can thin out a hypothesis by chance; while the scans cannot
  tell two places apart, the weights of both are nearly equal and resampling them only adds
  that noise. Skipping it, the weights keep multiplying the evidence instead, so a hypothesis
  that a near-symmetric room's twin outnumbers is still there, with its weight, when the
  distinguishing feature comes into view;
- after an injection amcl zeroes both averages, so both restart from the next scan; in tracking
  (w_fast dithering about w_slow) that happens every few updates, and a kidnap right after such
  a restart sets both to the kidnapped level and is never noticed (measured: no recovery at
  all). Here only w_fast restarts, from w_slow: the injection rate stays about
  α_fast·(1 − w_avg/w_slow) (no runaway) and w_slow keeps its long memory. (Without any restart,
  as in Probabilistic Robotics, the depot loop fails: the likelihood is 30 % lower on its far
  side, w_fast sits that far below w_slow, a third of the particles are random poses there and
  an aliased aisle takes over: RMSE 1 m);
- a scan without a single valid beam leaves the weights alone and does not resample (nav2 would
  resample on uniform likelihoods, which only adds variance);
- yaw bins wrap at ±π when clustering;
- a particle that is not in a free cell weighs 0 (``sensor_model``: no impossible poses); a
  cloud with no particle left in free space is certainly wrong and is replaced at once by
  ``max_particles`` scan-consistent random poses (nav2 would divide by a zero total);
- ``likelihood_field_prob`` raises nav2's product of the beams' pz to ``likelihood_power`` ≤ 1
  (nav2: 1), and the weights are updated in logs. The product takes the beams for independent
  evidence, and they are not: neighbouring beams see the same surface and share the map's and
  the merge's errors, so each scan is counted several times over and the cloud is overconfident.
  Raising the likelihood to a power below 1 (tempering) is the usual remedy for evidence counted
  more than once. amcl's sum 1 + Σ pz³ errs the other way: a feature that only 2 of 60 beams see
  (a ring corridor's alcove, the end of an aisle) moves it by a few per cent per scan, so telling
  two places apart by it takes many seconds of driving. The chair's choice is measured in
  ``localiser``;
- rivals (``rival_check_every`` > 0; off by default, as nav2 has none): after a global start, a
  relocalisation or a kidnap's recovery, search now and then for a pose far from the estimate
  that explains the scan about as well, and follow it once found (``Amcl._rival_share``). Once
  resampled onto one twin of a symmetric room the cloud cannot tell there was another; the
  health then says uncertain instead of converged on what may be the wrong twin. The filter's
  own other clusters are candidates too: a far cluster holding a tenth of the weight is a live
  hypothesis, even when the random candidates miss its basin;
- twins: a rival found (one that explains the scan at least ``RIVAL_RATIO`` as well) is
  followed, scan by scan, as a second hypothesis: the running log-odds of the estimate against
  it under the filter's own laser model, both poses refined on every scan (``twin_evidence``),
  older evidence fading (``TWIN_EVIDENCE_KEPT``). The health says uncertain until the scans
  favour one of them ``TWIN_ODDS`` : 1. Then, if the
  estimate won, the particles in the twin's basin are weighed out (the cloud's own weights, after
  resamplings that thin either hypothesis by chance, can hold the twin for seconds longer: a
  ring corridor's estimate jumped 5.9 m onto it 1.2 s after the scans had ruled it out); if the
  twin won, the estimate's cluster is moved onto it by the symmetry's transform (the cloud,
  resampled onto the wrong twin, has no particle left at the truth to recover with). Without
  this the health judged each rival search alone, and one search that refined the twin poorly
  (0.90 of the estimate in an exactly symmetric room) read as converged on the wrong twin.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from tandem.chair_runtime.localisation.motion_model import sample_diff_drive
from tandem.chair_runtime.modes import LocalisationHealth
from tandem.chair_runtime.localisation.sensor_model import LikelihoodField
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError
from tandem.common.se2 import compose, invert, wrap_angle
from tandem.map_tools.grid import OccupancyGrid
from tandem.map_tools.raycast import march_rays

#: pf_kdtree bin size (x m, y m, yaw rad), as amcl.
BIN_SIZE = (0.5, 0.5, np.deg2rad(10.0))
_N_YAW_BINS = int(round(2.0 * np.pi / BIN_SIZE[2]))
_NEIGHBOURS = np.array(list(itertools.product((-1, 0, 1), repeat=3)), dtype=np.int64)
#: nav2's pf_update_converged: every particle within this (m) of the mean in x and y.
CONVERGED_DIST = 0.5
#: the laser models, by nav2's names (its third, ``beam``, casts rays and is not offered)
LASER_MODELS = ("likelihood_field", "likelihood_field_prob")


@dataclass(frozen=True)
class AmclParams:
    """The algorithmic nav2_amcl parameters, with nav2's names and defaults.

    ``laser_min_range`` / ``laser_max_range`` ≤ 0 mean "use the scan's". Recovery is off by
    default (alphas 0.0, as nav2); 0.001 / 0.1 turn it on.
    """

    alpha1: float = 0.2  # rotation noise from rotation
    alpha2: float = 0.2  # rotation noise from translation
    alpha3: float = 0.2  # translation noise from translation
    alpha4: float = 0.2  # translation noise from rotation
    laser_likelihood_max_dist: float = 2.0
    laser_min_range: float = -1.0
    laser_max_range: float = -1.0
    laser_model_type: str = "likelihood_field"  # or "likelihood_field_prob": the beams' product (module doc)
    likelihood_power: float = 1.0  # not nav2's: likelihood_field_prob's product raised to this power (module doc)
    max_beams: int = 60
    min_particles: int = 500
    max_particles: int = 2000
    pf_err: float = 0.05
    pf_z: float = 0.99  # nav2 plugs this in as the quantile itself, not Φ⁻¹(0.99)
    random_pose_candidates: int = 1  # not nav2's; 1 = nav2's uniform random poses (module doc)
    recovery_alpha_slow: float = 0.0
    recovery_alpha_fast: float = 0.0
    resample_interval: int = 1
    resample_threshold: float = 0.0  # not nav2's: resample only below this effective share (0: always; module doc)
    sigma_hit: float = 0.2
    update_min_a: float = 0.2
    update_min_d: float = 0.25
    z_hit: float = 0.5
    z_rand: float = 0.5
    rival_check_every: int = 0  # not nav2's: filter steps between searches for a rival pose (0: never; module doc)
    short_beam_skip: float = 0.0  # not nav2's: tracking a given pose, leave out beams this much (m) short of the map
    rival_candidates: int = 5000

    def __post_init__(self) -> None:
        if self.laser_model_type not in LASER_MODELS:
            raise InputError(f"amcl params: laser_model_type must be one of {', '.join(LASER_MODELS)}, "
                             f"got {self.laser_model_type!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "laser_model_type" and not np.isfinite(value):
                raise InputError(f"amcl params: {f.name} must be finite, got {value}")
        positive = ("laser_likelihood_max_dist", "pf_err", "sigma_hit")
        non_negative = ("alpha1", "alpha2", "alpha3", "alpha4", "update_min_a", "update_min_d", "z_hit", "z_rand",
                        "short_beam_skip")
        for name in positive:
            if getattr(self, name) <= 0:
                raise InputError(f"amcl params: {name} must be > 0, got {getattr(self, name)}")
        for name in non_negative:
            if getattr(self, name) < 0:
                raise InputError(f"amcl params: {name} must be ≥ 0, got {getattr(self, name)}")
        if not 0.0 < self.likelihood_power <= 1.0:
            raise InputError(f"amcl params: likelihood_power must lie in (0, 1], got {self.likelihood_power}")
        for name in ("recovery_alpha_slow", "recovery_alpha_fast", "resample_threshold"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"amcl params: {name} must lie in [0, 1], got {getattr(self, name)}")
        if int(self.rival_check_every) != self.rival_check_every or self.rival_check_every < 0:
            raise InputError(f"amcl params: rival_check_every must be an integer ≥ 0, got {self.rival_check_every}")
        for name in ("max_beams", "min_particles", "random_pose_candidates", "resample_interval", "rival_candidates"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise InputError(f"amcl params: {name} must be an integer ≥ 1, got {getattr(self, name)}")
        if int(self.max_particles) != self.max_particles or self.max_particles < self.min_particles:
            raise InputError(
                f"amcl params: max_particles must be an integer ≥ min_particles ({self.min_particles}), "
                f"got {self.max_particles}"
            )

    @property
    def alphas(self) -> tuple[float, float, float, float]:
        return (self.alpha1, self.alpha2, self.alpha3, self.alpha4)


#: a beam "is explained" when its end point lies this close to a mapped obstacle's edge (m)
EXPLAINED_WITHIN_M = 0.1
#: fewer explained beams than this share: the map does not agree with the scan from the estimate
LOST_BELOW_EXPLAINED = 1.0 / 3.0
#: a reported cluster holding less of the weight than this: competing hypotheses
ONE_HYPOTHESIS_WEIGHT = 0.9
#: a reported cluster whose positions spread wider than this σ (m, along its widest axis): no one pose
#: yet — its 2σ would not lie within nav2's converged distance (CONVERGED_DIST) of the estimate
ONE_POSE_SPREAD_M = 0.5 * CONVERGED_DIST
#: a pose this far from the estimate that explains the scan at least RIVAL_RATIO as well is a rival
RIVAL_APART_M, RIVAL_APART_RAD = 1.0, 0.5
RIVAL_RATIO = 0.95
#: rival searches at every filter step after a (re)start, before settling to every rival_check_every
RIVAL_EAGER_SEARCHES = 30
#: the scans must favour one of a pose and its twin this much (running likelihood ratio under the
#: filter's laser model) before the filter tells them apart
TWIN_ODDS = 9.0
#: the share of a twin's log-odds kept from one filter update to the next: each update follows
#: update_min_d (5 cm) or more of motion, so evidence fades over about 100 updates, 5 m of driving.
#: Refining both poses on a cell-wise likelihood field adds noise of σ ≈ 0.03 a scan even in an
#: exactly symmetric room, and a plain sum of it wandered to 9 : 1 within 72 s there (measured:
#: symmetric_101, seed 1); kept at 0.99 the same scans stayed within 0.65 of even
TWIN_EVIDENCE_KEPT = 0.99
#: twins followed at once (a room symmetric under a half turn has one; k-fold symmetry k − 1)
MAX_TWINS = 8


@dataclass(frozen=True)
class AmclEstimate:
    """map → base pose: the heaviest cluster's mean, with the covariance of all particles, and
    what the last scan says of it."""

    pose: np.ndarray  # (3,) x, y, yaw in the map frame
    covariance: np.ndarray  # (3, 3) over (x, y, yaw), yaw residuals wrapped about the mean
    n_particles: int
    n_clusters: int
    cluster_weight: float  # share of the total weight in the reported cluster
    converged: bool  # nav2's test: all particles within 0.5 m of their mean in x and y
    explained: float = float("nan")  # share of the last scan's beams ending within 10 cm of the map from ``pose``
    pose_free: bool = True  # ``pose`` stands in free space (``LikelihoodField.pose_possible``)
    rival: float = 0.0  # how well an unresolved pose far from ``pose`` explains the scan, as a share of ``pose``'s
    spread_m: float = 0.0  # σ of the reported cluster's positions along its widest axis
    twins: int = 0  # rivals followed that the scans have not yet told from ``pose`` (TWIN_ODDS)

    @property
    def health(self) -> LocalisationHealth:
        """:func:`localisation_health` of this estimate."""
        return localisation_health(self)


def localisation_health(estimate: AmclEstimate | None) -> LocalisationHealth:
    """Converged, uncertain or lost — from the scan, not from the filter's confidence in itself.

    - **lost**: no estimate; or its pose is not in free space (a free cell, or a speckle of
      unobserved floor amid free cells: ``LikelihoodField.pose_possible``); or fewer than a third of the last
      scan's beams end within 10 cm of a mapped obstacle seen from it (measured on a figure-8 lap
      in the lab: 58 % at the worst while tracking, 83 % typically; 7–18 % from the wrong place a
      global start first reports);
    - **uncertain**: the scan agrees, but the reported cluster holds under 90 % of the weight
      (another hypothesis is alive: a global start, a near-symmetric room, a recovery), or a pose
      at least 1 m or 0.5 rad away once explained the scan at least 95 % as well and the scans
      since have not favoured either of the two 9 : 1 (``twins``: a symmetric room's twin; the
      cloud, once resampled onto one twin, cannot tell), or the reported cluster
      is itself spread wider than σ = 0.25 m (a global start's cloud still smeared along a ring
      corridor forms one connected cluster: measured σ 2.5 m, its mean 0.6 m off, while tracking
      σ is 0.06–0.08 m);
    - **converged**: otherwise.

    Not nav2's ``converged`` flag (all particles within 0.5 m of their mean): the few random
    poses recovery keeps injecting clear it in about one scan in ten while tracking perfectly,
    and it says nothing of whether the cloud agrees with the map."""
    if estimate is None:
        return LocalisationHealth.LOST
    if not estimate.pose_free or not estimate.explained >= LOST_BELOW_EXPLAINED:
        return LocalisationHealth.LOST
    if (estimate.cluster_weight < ONE_HYPOTHESIS_WEIGHT or estimate.twins > 0
            or estimate.spread_m > ONE_POSE_SPREAD_M):
        return LocalisationHealth.UNCERTAIN
    return LocalisationHealth.CONVERGED


# -- filter pieces, each usable (and tested) on its own -----------------------------------------
def low_variance_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` draws ∝ ``weights`` with one random offset (Probabilistic Robotics p. 110).

    Particle i gets ⌊n·wᵢ⌋ or ⌈n·wᵢ⌉ copies, so no spurious variance is added.
    """
    w = np.asarray(weights, dtype=float)
    total = w.sum()
    if not (np.isfinite(total) and total > 0) or (w < 0).any():
        raise InputError("low_variance_resample: weights must be non-negative with a positive finite sum")
    cdf = np.cumsum(w / total)
    u = (rng.uniform(0.0, 1.0) + np.arange(n)) / n
    return np.minimum(np.searchsorted(cdf, u, side="right"), w.size - 1)


def kld_sample_limit(
    k: np.ndarray | int, *, pf_err: float, pf_z: float, min_particles: int, max_particles: int
) -> np.ndarray:
    """Particles needed for k occupied bins (Fox 2001, via the Wilson–Hilferty χ² quantile)."""
    k = np.asarray(k, dtype=float)
    km1 = np.maximum(k - 1.0, 1.0)
    b = 2.0 / (9.0 * km1)
    n = np.ceil(km1 / (2.0 * pf_err) * (1.0 - b + np.sqrt(b) * pf_z) ** 3)
    return np.where(k <= 1, max_particles, np.clip(n, min_particles, max_particles)).astype(np.int64)


def _bin_codes(particles: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Integer bin keys (n, 3) with yaw wrapped to 0…35, x/y shifted to leave a 1-bin margin,
    their scalar codes (n,), and the (x, y) spans used to encode them."""
    keys = np.floor(particles / np.asarray(BIN_SIZE)).astype(np.int64)
    keys[:, 2] %= _N_YAW_BINS
    keys[:, :2] -= keys[:, :2].min(axis=0) - 1
    spans = keys[:, :2].max(axis=0) + 2
    codes = (keys[:, 0] * spans[1] + keys[:, 1]) * _N_YAW_BINS + keys[:, 2]
    return keys, codes, (int(spans[0]), int(spans[1]))


def cluster_labels(particles: np.ndarray) -> tuple[np.ndarray, int]:
    """Cluster label per particle: connected components of occupied bins (26-neighbourhood)."""
    keys, codes, (_, ny) = _bin_codes(particles)
    uniq, first, inverse = np.unique(codes, return_index=True, return_inverse=True)
    cand = keys[first][:, None, :] + _NEIGHBOURS  # (k, 27, 3); margins keep x, y ≥ 0
    cand[..., 2] %= _N_YAW_BINS
    cand_codes = (cand[..., 0] * ny + cand[..., 1]) * _N_YAW_BINS + cand[..., 2]
    pos = np.minimum(np.searchsorted(uniq, cand_codes), uniq.size - 1)
    src, nb = np.nonzero(uniq[pos] == cand_codes)
    graph = coo_matrix((np.ones(src.size), (src, pos[src, nb])), shape=(uniq.size, uniq.size))
    n_clusters, bin_label = connected_components(graph, directed=False)
    return bin_label[inverse], int(n_clusters)


def weighted_mean_pose(poses: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted mean of (x, y) and circular mean of yaw."""
    w = weights / weights.sum()
    yaw = np.arctan2(w @ np.sin(poses[:, 2]), w @ np.cos(poses[:, 2]))
    return np.array([w @ poses[:, 0], w @ poses[:, 1], yaw])


def weighted_covariance(poses: np.ndarray, weights: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Weighted (3, 3) covariance about ``mean``, yaw residuals wrapped to [−π, π)."""
    r = poses - mean
    r[:, 2] = wrap_angle(r[:, 2])
    w = weights / weights.sum()
    return (w[:, None] * r).T @ r


def apart_from(poses: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Which of ``poses`` lie RIVAL_APART_M or RIVAL_APART_RAD from ``pose``."""
    d = np.hypot(poses[:, 0] - pose[0], poses[:, 1] - pose[1])
    turn = np.abs(wrap_angle(poses[:, 2] - pose[2]))
    return (d >= RIVAL_APART_M) | (turn >= RIVAL_APART_RAD)


def climb(poses: np.ndarray, score, *, step: tuple[float, float, float] = (0.2, 0.2, 0.1),
          rounds: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Coordinate ascent of ``score`` from each of ``poses`` (n, 3): try ± ``step`` on each axis,
    keep the best, halve the steps of a pose that did not move. Batched over the poses; returns
    the poses reached and their scores."""
    poses = np.array(poses, dtype=float)
    steps = np.tile(np.asarray(step, dtype=float), (poses.shape[0], 1))
    current = score(poses)
    moves = np.vstack([np.eye(3), -np.eye(3)])  # (6, 3)
    for _ in range(rounds):
        trial = poses[:, None, :] + moves[None, :, :] * steps[:, None, :]  # (n, 6, 3)
        trial_score = score(trial.reshape(-1, 3)).reshape(poses.shape[0], 6)
        k = np.argmax(trial_score, axis=1)
        better = trial_score[np.arange(poses.shape[0]), k] > current
        poses[better] = trial[better, k[better]]
        current[better] = trial_score[better, k[better]]
        steps[~better] *= 0.5
    poses[:, 2] = wrap_angle(poses[:, 2])
    return poses, current


def twin_evidence(pose: np.ndarray, twin_map: np.ndarray,
                  log_likelihood: Callable[[np.ndarray], np.ndarray]) -> tuple[float, np.ndarray, np.ndarray]:
    """One scan's evidence for ``pose`` against its twin ``twin_map`` ⊕ ``pose``: ℓ(pose) − ℓ(twin)
    under ``log_likelihood`` ((n, 3) poses → (n,) logs), each pose first refined by ``climb`` (a
    filter's best particle near either would stand there), with the refined twin and the twin
    map to carry on to the next scan (refined twin ⊕ pose⁻¹: a map found from one scan is a
    degree or so off, and re-using it unrefined biases the odds). +∞ when only the twin stands
    where the chair cannot, or when refining took it to within RIVAL_APART of ``pose`` (scan by
    scan, a twin that is no local peak climbs into ``pose``'s: the same place, no twin); −∞ when
    only ``pose`` stands where the chair cannot, 0 when both do."""
    refined, (own, twin) = climb(np.vstack([pose, compose(twin_map, pose)]), log_likelihood,
                                 step=(0.05, 0.05, 0.02))
    if not apart_from(refined[1:], refined[0])[0]:
        evidence = math.inf
    elif not np.isfinite(own) or not np.isfinite(twin):
        evidence = 0.0 if np.isfinite(own) == np.isfinite(twin) else (math.inf if np.isfinite(own) else -math.inf)
    else:
        evidence = float(own - twin)
    return evidence, refined[1], compose(refined[1], invert(pose))


@dataclass(eq=False)  # compared by identity: its fields are arrays
class _Twin:
    """A rival followed as a second hypothesis: where it stood at the last scan, the transform
    from the estimate to it, and the running log-odds of the estimate against it."""

    pose: np.ndarray
    map: np.ndarray
    log_odds: float = 0.0


def _as_pose(value: object, name: str) -> np.ndarray:
    pose = np.asarray(value, dtype=float)
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise InputError(f"amcl: {name} must be a finite (x, y, yaw), got {value!r}")
    return pose


class Amcl:
    """The particle filter; ``update`` once per combined scan with the odom → base pose."""

    def __init__(self, grid: OccupancyGrid, params: AmclParams | None = None, *, rng: np.random.Generator) -> None:
        self.params = params or AmclParams()
        p = self.params
        rows, cols = np.nonzero(grid.free)
        if rows.size == 0:
            raise InputError("amcl: the map has no free cells to localise in")
        self.grid = grid
        self.rng = rng
        self.field = LikelihoodField(
            grid, max_dist=p.laser_likelihood_max_dist, z_hit=p.z_hit, z_rand=p.z_rand, sigma_hit=p.sigma_hit
        )
        self._free_colrow = np.stack([cols, rows], axis=-1)
        self._particles = np.zeros((0, 3))
        self._weights = np.zeros(0)
        self._injected = np.zeros(0, dtype=bool)  # drawn at random in the last resample
        self._odom_ref: np.ndarray | None = None  # odom pose at the last filter step
        self._w_slow = self._w_fast = 0.0
        self._sensor_updates = 0
        self._spread_pending = False  # global localisation: place the particles at the first scan
        self._restart_pending = False  # global localisation: restart w_slow / w_fast once converged
        self._estimate: AmclEstimate | None = None
        self._tracked: AmclEstimate | None = None  # the last update's estimate, if it was converged
        self._pose_held = False  # tracking a given pose, never lost since (``short_beam_skip``)
        self._last_weighed: tuple[np.ndarray, float] | None = None  # ``last_weighed``
        self._rival = 0.0  # the last rival search's finding (``AmclEstimate.rival``)
        self._rival_map: np.ndarray | None = None  # rival ⊕ estimate⁻¹ at the last search that found one
        self._rivals_open = False  # whether the scan alone must rule rivals out (not after a given pose)
        self._twins: list[_Twin] = []  # rivals followed, not yet told from the estimate
        self._ruled_out: list[np.ndarray] = []  # twin ⊕ estimate⁻¹ of the twins the scans told apart
        self._twins_anchor: np.ndarray | None = None  # the estimate the twins were last weighed against
        self._rival_searches = 0  # since rivals were last opened
        # the rival search draws from its own stream, so that turning it on leaves the filter's as it was
        self._rival_rng = rng.spawn(1)[0] if p.rival_check_every else None

    # -- state ------------------------------------------------------------------------------
    @property
    def particles(self) -> np.ndarray:
        """(n, 3) map-frame particle poses (read-only view)."""
        view = self._particles.view()
        view.flags.writeable = False
        return view

    @property
    def weights(self) -> np.ndarray:
        """(n,) normalised particle weights (read-only view)."""
        view = self._weights.view()
        view.flags.writeable = False
        return view

    @property
    def injected(self) -> np.ndarray:
        """(n,) True for the particles the last resample drew at random (recovery activity)."""
        view = self._injected.view()
        view.flags.writeable = False
        return view

    @property
    def last_weighed(self) -> tuple[np.ndarray, float] | None:
        """The (m, 2) base-frame end points and the range_max of the last scan that weighed the
        particles (a new tuple at each sensor update; None before one)."""
        return self._last_weighed

    @property
    def rival_map(self) -> np.ndarray | None:
        """rival ⊕ estimate⁻¹ from the last rival search: the map transform that takes the estimate
        to the best pose far from it (``AmclEstimate.rival`` says how well that pose explains the
        scan: about 1, and this is a symmetry's transform), or None."""
        return None if self._rival_map is None else self._rival_map.copy()

    @property
    def initialised(self) -> bool:
        return self._particles.shape[0] > 0

    def estimate(self) -> AmclEstimate | None:
        """The current pose estimate, or None before an initial pose / global localisation."""
        if self._estimate is None and self.initialised:
            self._estimate = self._compute_estimate()
        return self._estimate

    # -- initialisation ---------------------------------------------------------------------
    def set_initial_pose(self, pose: np.ndarray, cov: np.ndarray) -> None:
        """Sample ``max_particles`` from N(pose, cov); the next scan is used without gating."""
        mean = _as_pose(pose, "initial pose")
        cov = np.asarray(cov, dtype=float)
        if cov.shape != (3, 3) or not np.isfinite(cov).all():
            raise InputError(f"amcl: initial pose covariance must be a finite 3×3 matrix, got shape {cov.shape}")
        if not np.allclose(cov, cov.T) or np.linalg.eigvalsh(cov).min() < -1e-12:
            raise InputError("amcl: initial pose covariance must be symmetric positive semi-definite")
        particles = self.rng.multivariate_normal(mean, cov, size=self.params.max_particles, method="eigh")
        particles[:, 2] = wrap_angle(particles[:, 2])
        self._reset(particles)
        self._rivals_open = False  # the operator's word, carried on by tracking, rules out a far twin
        self._pose_held = True  # and, until the estimate is lost, lets short beams be left out

    def global_localisation(self) -> None:
        """Spread ``max_particles`` uniformly over the map's free space, yaw uniform; the first
        scan with returns replaces them by as many scan-consistent random poses (module doc)."""
        self._reset(self._random_poses(self.params.max_particles))
        self._spread_pending = self._restart_pending = True
        self._open_rivals()

    def _reset(self, particles: np.ndarray) -> None:
        self._particles = particles
        self._weights = np.full(particles.shape[0], 1.0 / particles.shape[0])
        self._injected = np.zeros(particles.shape[0], dtype=bool)
        self._w_slow = self._w_fast = 0.0
        self._odom_ref = None
        self._sensor_updates = 0
        self._spread_pending = self._restart_pending = False
        self._estimate = None
        self._rival, self._rival_map = 0.0, None
        self._twins, self._ruled_out, self._twins_anchor = [], [], None
        self._tracked, self._pose_held = None, False

    def _random_poses(self, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """Uniform over free cells (uniform within each cell), yaw uniform."""
        rng = rng or self.rng
        cells = self._free_colrow[rng.integers(0, self._free_colrow.shape[0], size=n)]
        xy = self.grid.cell_to_world(cells + rng.uniform(-0.5, 0.5, size=(n, 2)))
        return np.column_stack([xy, rng.uniform(-np.pi, np.pi, size=n)])

    def _scan_consistent_poses(self, n: int, endpoints: np.ndarray, range_max: float) -> np.ndarray:
        """The ``n`` of ``n · random_pose_candidates`` uniform random poses that best explain the
        scan (highest 1 + Σ pz³), in random order; with one candidate each, just uniform poses."""
        k = self.params.random_pose_candidates
        if k == 1 or n == 0:
            return self._random_poses(n)
        candidates = self._random_poses(n * k)
        score = self.field.likelihood(candidates, endpoints, range_max)
        best = np.argpartition(-score, n - 1)[:n]
        return candidates[self.rng.permutation(best)]

    # -- the filter step ------------------------------------------------------------------------
    def update(
        self, odom_pose: np.ndarray, scan: LaserScan, laser_pose_in_base: np.ndarray = (0.0, 0.0, 0.0)
    ) -> AmclEstimate | None:
        """One filter step; None while uninitialised or while the odometry has not moved enough."""
        odom = _as_pose(odom_pose, "odom pose")
        laser_pose = _as_pose(laser_pose_in_base, "laser pose in base")
        p = self.params
        range_max = p.laser_max_range if p.laser_max_range > 0 else float(scan.range_max)
        range_min = p.laser_min_range if p.laser_min_range > 0 else float(scan.range_min)
        if not (np.isfinite(range_max) and range_max > 0):
            raise InputError(f"amcl: scan range_max must be a finite number > 0, got {scan.range_max}")
        if not self.initialised:
            return None
        if self._odom_ref is not None:
            d = odom - self._odom_ref
            d[2] = wrap_angle(d[2])
            if not (abs(d[0]) > p.update_min_d or abs(d[1]) > p.update_min_d or abs(d[2]) > p.update_min_a):
                return None
            self._particles = sample_diff_drive(self._particles, self._odom_ref, odom, alphas=p.alphas, rng=self.rng)
        self._odom_ref = odom
        self._estimate = None

        endpoints = self.field.endpoints(
            scan, max_beams=p.max_beams, laser_pose=laser_pose, range_min=range_min, range_max=range_max
        )
        if p.short_beam_skip > 0 and self._pose_held and self._tracked is not None and not self._rivals_open:
            endpoints = self._without_short_beams(endpoints, laser_pose, range_max)
        if endpoints.shape[0] == 0:
            return self.estimate()
        if self._spread_pending:  # this scan places the particles; the next one weighs them
            self._particles = self._scan_consistent_poses(p.max_particles, endpoints, range_max)
            self._weights = np.full(p.max_particles, 1.0 / p.max_particles)
            self._spread_pending = False
            return self.estimate()
        with np.errstate(divide="ignore"):
            log_w = np.log(self._weights) + self.log_likelihood(self._particles, endpoints, range_max)
        if not np.isfinite(log_w).any():  # every particle that weighs stands where the chair cannot
            self._relocalise(endpoints, range_max)
            self._odom_ref = odom  # placed at this scan: the next step moves them from here
            return self.estimate()
        self._sensor_update(log_w)
        self._sensor_updates += 1
        self._last_weighed = (endpoints, range_max)
        if self._sensor_updates % p.resample_interval == 0 and self._resample_due():
            self._resample(endpoints, range_max)
        self._weigh_twins(endpoints, range_max)
        if p.rival_check_every and self._rivals_open and (
                self._rival_searches < RIVAL_EAGER_SEARCHES or self._sensor_updates % p.rival_check_every == 0):
            self._rival = self._rival_share(self.estimate().pose, endpoints, range_max)
            self._rival_searches += 1
            if self._rival >= RIVAL_RATIO:
                pose = self.estimate().pose
                self._follow_twin(pose, compose(self._rival_map, pose))
        estimate = self._estimate = self._judged(self.estimate(), endpoints)
        self._tracked = estimate if estimate.health is LocalisationHealth.CONVERGED else None
        self._pose_held = self._pose_held and estimate.health is not LocalisationHealth.LOST
        if self._restart_pending and estimate.converged:  # averages from now on describe tracking
            self._w_slow = self._w_fast = 0.0
            self._restart_pending = False
        return estimate

    def _without_short_beams(self, endpoints: np.ndarray, laser_pose: np.ndarray, range_max: float) -> np.ndarray:
        """``endpoints`` less the beams that end ``short_beam_skip`` or more short of the first
        mapped obstacle along them, seen from the last converged estimate, and not on a mapped
        obstacle either: something the map does not show stood in their way (module doc). All of
        them when that would leave under a third: then it is the estimate that is in doubt."""
        pose = self._tracked.pose
        origin = compose(pose, laser_pose)
        rays = endpoints - np.asarray(laser_pose[:2], dtype=float)
        ranges = np.hypot(rays[:, 0], rays[:, 1])
        expected = march_rays(self.grid, origin[:2], pose[2] + np.arctan2(rays[:, 1], rays[:, 0]), range_max)
        unmapped = self.field.end_point_distances(pose, endpoints) > EXPLAINED_WITHIN_M
        short = unmapped & (ranges < expected - self.params.short_beam_skip)
        if (~short).sum() < LOST_BELOW_EXPLAINED * endpoints.shape[0]:
            return endpoints
        return endpoints[~short]

    def _judged(self, estimate: AmclEstimate, endpoints: np.ndarray) -> AmclEstimate:
        """``estimate`` with what this scan says of it: the share of beams it explains, and
        whether its pose stands in free space."""
        d = self.field.end_point_distances(estimate.pose, endpoints)
        return replace(estimate, explained=float(np.mean(d <= EXPLAINED_WITHIN_M)),
                       pose_free=bool(self.field.pose_possible(estimate.pose[None])[0]), rival=self._rival,
                       twins=len(self._twins))

    def _follow_twin(self, pose: np.ndarray, twin: np.ndarray) -> None:
        """Follow ``twin`` of the estimate ``pose`` as a second hypothesis, unless it is one
        already followed or one the scans have ruled out (one scan that fits a near-symmetric
        room's twin as well is no reason to doubt what many scans told)."""
        known = [t.pose for t in self._twins] + [compose(m, pose) for m in self._ruled_out]
        if len(self._twins) >= MAX_TWINS or any(not apart_from(k[None], twin)[0] for k in known):
            return
        self._twins.append(_Twin(pose=np.array(twin, dtype=float), map=compose(twin, invert(pose))))
        self._twins_anchor = np.array(pose, dtype=float)

    def _weigh_twins(self, endpoints: np.ndarray, range_max: float) -> None:
        """Add this scan's evidence to each twin followed (``twin_evidence``) and act on the ones
        the scans have told from the estimate (module doc: twins)."""
        if self._twins_anchor is None:
            return
        pose = self.estimate().pose
        if apart_from(pose[None], self._twins_anchor)[0]:  # the estimate jumped since the last scan
            onto = [t for t in self._twins if not apart_from(pose[None], t.pose)[0]]
            if not onto:  # elsewhere altogether (a recovery): the twins were another pose's
                self._twins, self._ruled_out, self._twins_anchor = [], [], None
                return
            self._reanchor(onto[0], pose)  # onto a twin's cluster
        if not self._twins:
            self._twins_anchor = pose.copy()
            return
        threshold = math.log(TWIN_ODDS)
        for twin in self._twins:
            evidence, twin.pose, twin.map = twin_evidence(
                pose, twin.map, lambda q: self.log_likelihood(q, endpoints, range_max))
            twin.log_odds = TWIN_EVIDENCE_KEPT * twin.log_odds + evidence
        favoured = min(self._twins, key=lambda t: t.log_odds)
        if favoured.log_odds <= -threshold:  # the scans favour a twin: the estimate's cluster moves onto it
            near = ~apart_from(self._particles, pose) & apart_from(self._particles, favoured.pose)
            self._particles = self._particles.copy()
            self._particles[near] = compose(favoured.map, self._particles[near])
            self._estimate = None
            self._reanchor(favoured, self.estimate().pose)
            self._open_rivals()  # a new estimate: its own twins are searched for at once
        pose = self.estimate().pose
        for twin in [t for t in self._twins if t.log_odds >= threshold]:  # told apart: forget the twin
            self._twins.remove(twin)
            self._ruled_out.append(twin.map)
            self._weigh_out(~apart_from(self._particles, twin.pose) & apart_from(self._particles, pose))
        self._twins_anchor = self.estimate().pose.copy()

    def _reanchor(self, onto: _Twin, new_pose: np.ndarray) -> None:
        """The estimate moved onto twin ``onto`` (now at ``new_pose``): with S its map (old
        estimate → twin), the old estimate is now S⁻¹ ⊕ ``new_pose``, a twin whose odds are the
        other way, and twin i (Mᵢ ⊕ old) is Mᵢ ⊕ S⁻¹ ⊕ ``new_pose``, its odds ℓ(new) − ℓ(i) =
        Lᵢ − L_onto. The old estimate's ruled-out twins were its own."""
        back, moved = invert(onto.map), onto.log_odds
        twins = [_Twin(pose=compose(back, new_pose), map=back, log_odds=-moved)]
        for t in self._twins:
            if t is not onto:
                m = compose(t.map, back)
                twins.append(_Twin(pose=compose(m, new_pose), map=m, log_odds=t.log_odds - moved))
        self._twins, self._ruled_out = twins, []

    def _weigh_out(self, out: np.ndarray) -> None:
        """Weights 0 for the particles ``out`` (the rest renormalised), unless that is all of them."""
        keep = self._weights * ~out
        if out.any() and keep.sum() > 0.0:
            self._weights = keep / keep.sum()
            self._estimate = None

    def _open_rivals(self) -> None:
        """From now only the scans tell where the chair is: search for rivals again, eagerly at first."""
        self._rivals_open, self._rival_searches = True, 0

    def _rival_share(self, pose: np.ndarray, endpoints: np.ndarray, range_max: float, *, keep: int = 8) -> float:
        """How well the best pose at least RIVAL_APART from ``pose`` explains the scan, as a share
        of how well ``pose`` does (Σ pz³, both refined by ``climb``): ~1 in a symmetric room.

        ``rival_candidates`` uniform free poses and the means of the filter's other clusters are
        scored, and the best ``keep`` of those far enough away are refined; a twin is found when
        a candidate lands in its basin (or a cluster of the cloud is already there), which on
        a 15 × 9 m room happens for about four searches in ten (a search costs as much as one
        update of that many particles). A rival found is followed: a symmetry maps the estimate
        to its twin by the same transform wherever the chair goes (rival ⊕ estimate⁻¹), so the
        next search starts from there too.

        Searched only when nothing but the scans tells where the chair is: after a global start
        or a relocalisation. From a given pose (the operator's), tracking carries that knowledge
        on, and a near-symmetric room's twin — which from one scan explains it almost as well a
        third of the time in the lab — is no reason to say "uncertain"."""
        rng = self._rival_rng
        candidates = self._random_poses(self.params.rival_candidates, rng)
        if self._rival_map is not None:
            candidates = np.vstack([compose(self._rival_map, pose)[None], candidates])
        candidates = np.vstack([self._cluster_means(), candidates])
        candidates = candidates[apart_from(candidates, pose)]
        if candidates.shape[0] == 0:
            return 0.0

        def score(poses: np.ndarray) -> np.ndarray:
            return self.field.likelihood(poses, endpoints, range_max) - 1.0

        s = score(candidates)
        best = candidates[np.argsort(-s)[:keep]]
        refined, refined_score = climb(np.vstack([pose[None], best]), score)
        own, rivals, rival_scores = refined_score[0], refined[1:], refined_score[1:]
        still_apart = apart_from(rivals, pose)
        rivals, rival_scores = rivals[still_apart], rival_scores[still_apart]
        if own <= 0.0 or rivals.shape[0] == 0:
            self._rival_map = None
            return 0.0
        k = int(np.argmax(rival_scores))
        self._rival_map = compose(rivals[k], invert(pose))
        return float(rival_scores[k] / own)

    def _clusters(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) each particle's cluster label and (k,) each cluster's total weight."""
        labels, n_clusters = cluster_labels(self._particles)
        return labels, np.bincount(labels, weights=self._weights, minlength=n_clusters)

    def _cluster_means(self) -> np.ndarray:
        """(k, 3) the weighted mean pose of each of the cloud's clusters that has any weight (one of
        particles all weighted 0, in walls, lingers until the next resample)."""
        labels, weight = self._clusters()
        return np.array([weighted_mean_pose(self._particles[labels == c], self._weights[labels == c])
                         for c in np.flatnonzero(weight > 0.0)]).reshape(-1, 3)

    def _relocalise(self, endpoints: np.ndarray, range_max: float) -> None:
        """Replace the whole cloud by ``max_particles`` scan-consistent random poses from free
        space (as a global localisation places them), the averages restarting with it."""
        self._reset(self._scan_consistent_poses(self.params.max_particles, endpoints, range_max))
        self._injected[:] = True
        self._restart_pending = True
        self._open_rivals()

    def log_likelihood(self, poses: np.ndarray, endpoints: np.ndarray, range_max: float) -> np.ndarray:
        """(n,) the log of the laser model's factor for (n, 3) map-frame ``poses`` and (m, 2)
        base-frame end points: how this filter weighs a particle there, −inf where it cannot stand."""
        if self.params.laser_model_type == "likelihood_field_prob":
            return self.params.likelihood_power * self.field.log_product(poses, endpoints, range_max)
        with np.errstate(divide="ignore"):
            return np.log(self.field.likelihood(poses, endpoints, range_max))

    def _sensor_update(self, log_w: np.ndarray) -> None:
        """New weights from log wᵢ + log pᵢ (normalised prior weights wᵢ, the laser model's pᵢ), in
        logs: a product of 60 beams' pz spans fifty orders of magnitude. w_avg = Σ wᵢ·pᵢ is the
        expected likelihood under the prior; ``update`` saw to a finite log wᵢ + log pᵢ."""
        top = float(log_w.max())
        weighted = np.exp(log_w - top)
        total = float(weighted.sum())
        self._weights = weighted / total
        w_avg = max(total * np.exp(top), np.finfo(float).tiny)  # 0 would read as "no average yet"
        p = self.params
        self._w_slow = w_avg if self._w_slow == 0.0 else self._w_slow + p.recovery_alpha_slow * (w_avg - self._w_slow)
        self._w_fast = w_avg if self._w_fast == 0.0 else self._w_fast + p.recovery_alpha_fast * (w_avg - self._w_fast)

    def _recovery_share(self) -> float:
        """max(0, 1 − w_fast / w_slow): the chance that a resample draw is a random pose."""
        return max(0.0, 1.0 - self._w_fast / self._w_slow) if self._w_slow > 0 else 0.0

    def _resample_due(self) -> bool:
        """Whether to resample now: always (nav2), or with ``resample_threshold`` only once the
        effective sample size 1 / Σ wᵢ² has fallen below that share of the particles, or when
        recovery asks for random poses (module doc)."""
        share = self.params.resample_threshold
        if share == 0.0 or self._recovery_share() > 0.0:
            return True
        return 1.0 / float(np.sum(self._weights**2)) < share * self._weights.size

    def _resample(self, endpoints: np.ndarray, range_max: float) -> None:
        p, rng = self.params, self.rng
        w_diff = self._recovery_share()
        n_max = p.max_particles
        # amcl's draw stream in random order: each draw a random pose with probability w_diff.
        stream = self._particles[low_variance_resample(self._weights, n_max, rng)][rng.permutation(n_max)]
        injected = rng.random(n_max) < w_diff
        stream[injected] = self._scan_consistent_poses(int(injected.sum()), endpoints, range_max)
        # Stop at the first draw whose count exceeds the KLD limit for the bins seen so far.
        _, codes, _ = _bin_codes(stream)
        new_bin = np.zeros(n_max, dtype=bool)
        new_bin[np.unique(codes, return_index=True)[1]] = True
        limit = kld_sample_limit(
            np.cumsum(new_bin),
            pf_err=p.pf_err,
            pf_z=p.pf_z,
            min_particles=p.min_particles,
            max_particles=n_max,
        )
        over = np.arange(1, n_max + 1) > limit
        n = int(np.argmax(over)) + 1 if over.any() else n_max
        random_poses = stream[:n][injected[:n]]
        copies = self._particles[low_variance_resample(self._weights, n - random_poses.shape[0], rng)]
        self._particles = np.concatenate([copies, random_poses])
        self._weights = np.full(n, 1.0 / n)
        self._injected = np.arange(n) >= copies.shape[0]
        if w_diff > 0.0:  # restart the short-run average from the long-run one (see module doc)
            self._w_fast = self._w_slow
        if random_poses.shape[0] > 0.1 * n:  # a recovery under way (a kidnap): only the scans tell again
            self._open_rivals()

    def _compute_estimate(self) -> AmclEstimate:
        particles, weights = self._particles, self._weights
        labels, cluster_w = self._clusters()
        best = int(np.argmax(cluster_w))
        in_best = labels == best
        pose = weighted_mean_pose(particles[in_best], weights[in_best])
        cov = weighted_covariance(particles, weights, weighted_mean_pose(particles, weights))
        cluster_cov = weighted_covariance(particles[in_best], weights[in_best], pose)
        spread = np.abs(particles[:, :2] - particles[:, :2].mean(axis=0))
        return AmclEstimate(
            pose=pose,
            covariance=cov,
            n_particles=int(particles.shape[0]),
            n_clusters=int(cluster_w.size),
            cluster_weight=float(cluster_w[best] / weights.sum()),
            converged=bool((spread <= CONVERGED_DIST).all()),
            spread_m=float(np.sqrt(max(0.0, np.linalg.eigvalsh(cluster_cov[:2, :2])[-1]))),
        )

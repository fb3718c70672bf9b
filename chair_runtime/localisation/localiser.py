"""The chair's localisation chain: scan matcher (odom → base_link) feeding AMCL (map → odom).

Per combined scan (10 Hz):

1. odometry: the scan matcher registers the scan, with the IMU yaw rate as its rotation prior,
   giving odom → base. (``odometry="wheel"`` uses the wheel odometry instead; measured in the
   simulated lab, the scan matcher is the better AMCL input, see ``LocaliserParams``.)
2. AMCL steps on that odometry and the scan (which is already in base_link, so the laser pose in
   base is the identity). When its update gate lets the step through, the correction

       T_map←odom = T_map←base(AMCL) ⊕ T_odom←base(odometry at that scan)⁻¹

   is refreshed (ROS amcl publishes exactly this transform).
3. the pose is T_map←odom ⊕ T_odom←base(latest odometry): available at every scan, although
   AMCL itself moves only every 0.25 m / 0.2 rad.

Pure: no I/O, no clocks; all randomness from the given generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tandem.chair_runtime.localisation.amcl import Amcl, AmclEstimate, AmclParams, localisation_health
from tandem.chair_runtime.localisation.scan_matcher import ScanMatcher, ScanMatcherParams
from tandem.chair_runtime.modes import LocalisationHealth
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError
from tandem.common.se2 import compose, invert
from tandem.map_tools.grid import OccupancyGrid

MODES = ("known", "global")
ODOMETRY_SOURCES = ("scan", "wheel")
#: particles handed to the log / display at most
MAX_DISPLAY_PARTICLES = 200


def _runtime_amcl_params() -> AmclParams:
    """nav2's defaults except, each measured on figure-8 laps in the simulated lab:

    - recovery on (alpha_slow 0.001, alpha_fast 0.1): the chair must survive a kidnap;
    - alpha1..4 0.05 (nav2 0.2, tuned for slipping robot bases): the chair's odometry drifts
      about 1 cm and 0.4° per 5 s; 0.2 spreads the cloud far wider than that, and the RMSE
      is 5.5–6 cm instead of 3 cm;
    - update_min_d / update_min_a 0.05 m / 0.05 rad (nav2 0.25 / 0.2): a slow chair otherwise
      goes seconds between corrections, and since each step's noise σ grows with the step,
      shorter steps spread the cloud less per metre. Depot loop, seeds 0–3: RMSE 4.4–5.3 cm at
      0.1 m / 0.1 rad, 3.6–3.9 cm at 0.05 / 0.05 (lab 2.1–2.2 → 2.4–2.8 cm, still well inside
      5 cm). A tracking update at 500 particles costs about 0.5 ms;
    - max_particles 5000 (nav2 2000): global localisation in the lab then converges at the
      first distinctive place; with 2000 it sometimes locks onto a wrong corridor. KLD brings
      tracking back down to min_particles (500), so the per-scan cost is unchanged there;
    - random_pose_candidates 100 (nav2's uniform random poses are 1): each random pose, at
      recovery and at the global start, is one of the best 1 % of uniform poses by the current
      scan (see ``amcl``). With uniform poses a kidnap in the near-symmetric lab often locks onto
      the 180°-rotated room (recovered in 2 of 4 seeds), and global localisation in the depot
      took 12–34 s (or longer); with 20 candidates 1 kidnap in 8 still locked on. The price is
      k · 100 likelihoods when k poses are injected: 0.5 M once at a global start (about 0.5 s),
      a few thousand per scan just after a kidnap;
    - rival_check_every 10 (not in nav2): about once a second of driving, look for a pose far from
      the estimate that explains the scan as well, and say "uncertain" while there is one. In an
      exactly symmetric room the cloud, once resampled onto one twin, holds it confidently:
      measured in the sweep, one global start reported converged on the twin for 15 s. A search
      of 5000 candidates costs about one 5000-particle update (3 ms) a second;
    - resample_threshold 0.5 (not in nav2, which resamples at every update; gmapping's value):
      resample only once the effective sample size has fallen below half the particles, or when
      recovery wants random poses. After a global start in a near-symmetric room the truth and
      its twin explain the scans equally until the room's one distinguishing feature comes into
      view, and resampling them at every update let chance thin out either. Measured in the
      sweep's global starts over seeds 0–3 (docs/results.md): 110 → 112 of 116 within 15 s on
      the worlds that are not symmetric, the ring corridor's misses 3 → 1, the warehouse's 3 → 2,
      and 3.0 → 0.9 s said converged while off; the known starts unchanged (64 / 64, ≤ 4.4 cm).
      The price: the turtlebot3 maps' global starts took 12.0 s on average instead of 10.2 s.
    - laser_model_type likelihood_field_prob with likelihood_power 0.3 (nav2: likelihood_field,
      amcl's 1 + Σ pz³; its product model has no power, i.e. 1): the beams' product, tempered
      (see ``amcl``). The sum hardly moves for a feature that few beams see, and such a feature
      is often all that tells two places apart: the end of a warehouse aisle, an alcove in a
      ring corridor. Measured in the sweep's global starts over seeds 0–3 (docs/results.md):
      112 → 114 of 116 within 15 s on the worlds that are not symmetric, the warehouse's four
      13.8–24.8 s → 3.6–13.6 s, the median time to converge 2.6 → 1.0 s, 0.8 → 0 s said
      converged while off. At power 1 (nav2's product) the cloud is overconfident: in seeds
      2–3, three misses in 52 runs, one of them an estimate lost 95 s into tracking. The price:
      tracking in the lab 0.8–1.0 → 1.8–2.2 cm RMSE, still well inside 5 cm.
    - short_beam_skip 0.5 m (not in nav2; its beam_skip_distance): tracking a given pose, beams
      stopped that far short of the map by something it does not show are left out (see
      ``amcl``). Known starts with 10 boxes the map lacks (`tandem sweep --unmapped 10`):
      21 → 30 of 30 generated worlds; the lab with 5 or 10 such boxes, seeds 0–3: 6 → 8 of 8.
      Without boxes the sweep's 64 known starts move by −1.0 … +0.3 cm (median −0.02 cm); the
      lab's kidnaps recover in 1.4–3.3 s instead of 1.3–2.9 s.
    """
    return AmclParams(
        alpha1=0.05, alpha2=0.05, alpha3=0.05, alpha4=0.05,
        update_min_d=0.05, update_min_a=0.05,
        max_particles=5000,
        random_pose_candidates=100,
        recovery_alpha_slow=0.001, recovery_alpha_fast=0.1,
        rival_check_every=10,
        resample_threshold=0.5,
        laser_model_type="likelihood_field_prob", likelihood_power=0.3, short_beam_skip=0.5,
    )


@dataclass(frozen=True)
class LocaliserParams:
    """How the chain is wired; the filters' own parameters live in their dataclasses."""

    amcl: AmclParams = field(default_factory=_runtime_amcl_params)
    scan_matcher: ScanMatcherParams = field(default_factory=ScanMatcherParams)
    odometry: str = "wheel"  # "wheel" or "scan" (laser odometry, IMU prior); see the module doc
    initial_sigma_xy: float = 0.1  # m: spread of the "known" start around the given pose
    initial_sigma_yaw: float = 0.05  # rad

    def __post_init__(self) -> None:
        if self.odometry not in ODOMETRY_SOURCES:
            raise InputError(f"localiser params: odometry must be one of {ODOMETRY_SOURCES}, got {self.odometry!r}")
        for name in ("initial_sigma_xy", "initial_sigma_yaw"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"localiser params: {name} must be > 0, got {value}")

    @property
    def initial_covariance(self) -> np.ndarray:
        return np.diag([self.initial_sigma_xy**2, self.initial_sigma_xy**2, self.initial_sigma_yaw**2])


class Localiser:
    """Scan matcher + AMCL, stepped once per combined scan; see the module docstring."""

    def __init__(
        self,
        grid: OccupancyGrid,
        *,
        mode: str,
        initial_pose: np.ndarray,
        rng: np.random.Generator,
        params: LocaliserParams | None = None,
    ) -> None:
        if mode not in MODES:
            raise InputError(f"localise: mode must be one of {MODES}, got {mode!r}")
        pose = np.asarray(initial_pose, dtype=float)
        if pose.shape != (3,) or not np.isfinite(pose).all():
            raise InputError(f"localise: initial_pose must be a finite (x, y, yaw), got {initial_pose!r}")
        self.params = params or LocaliserParams()
        self.mode = mode
        self.amcl = Amcl(grid, self.params.amcl, rng=rng)
        self.scan_matcher = ScanMatcher(self.params.scan_matcher)
        if mode == "known":
            self.amcl.set_initial_pose(pose, self.params.initial_covariance)
        else:
            self.amcl.global_localisation()
        self._t: float | None = None
        self._odom = np.zeros(3)  # latest odom → base used by AMCL
        self._map_odom: np.ndarray | None = None  # map → odom, once AMCL has seen a scan with returns
        self._last_estimate: AmclEstimate | None = None

    @property
    def odometry(self) -> np.ndarray:
        """The latest odom → base pose fed to AMCL."""
        return self._odom.copy()

    @property
    def map_to_odom(self) -> np.ndarray | None:
        """The current correction T_map←odom (None before the first estimate)."""
        return None if self._map_odom is None else self._map_odom.copy()

    @property
    def estimate(self) -> AmclEstimate | None:
        """AMCL's last estimate (pose at its last filter step, covariance, clusters)."""
        return self._last_estimate

    @property
    def health(self) -> LocalisationHealth:
        """Converged, uncertain or lost, as the last scan judged AMCL's estimate (lost before one)."""
        return localisation_health(self._last_estimate)

    def update(
        self, t: float, scan: LaserScan, *, odom_pose: np.ndarray, imu_yaw_rate: float
    ) -> np.ndarray | None:
        """Take one combined scan at time ``t``; returns the map pose (x, y, yaw) or None."""
        if not np.isfinite(t) or (self._t is not None and t <= self._t):
            raise InputError(f"localise: scan times must be finite and increasing, got {t} after {self._t}")
        wheel = np.asarray(odom_pose, dtype=float)
        if wheel.shape != (3,) or not np.isfinite(wheel).all():
            raise InputError(f"localise: odom_pose must be a finite (x, y, yaw), got {odom_pose!r}")
        dt = None if self._t is None else t - self._t
        self._t = float(t)
        if self.params.odometry == "scan":
            if dt is None:  # the first scan defines the scan matcher's odom frame: pose 0
                self.scan_matcher.update(scan, dt=1.0, imu_yaw_rate=None)
            else:
                self.scan_matcher.update(scan, dt=dt, imu_yaw_rate=imu_yaw_rate)
            self._odom = self.scan_matcher.pose
        else:
            self._odom = wheel.copy()

        has_returns = bool(scan.valid_mask().any())
        if self._map_odom is None and not has_returns:
            return None  # keep AMCL's ungated first step for the first scan it can weigh
        estimate = self.amcl.update(self._odom, scan)
        if estimate is not None and has_returns:
            self._last_estimate = estimate
            self._map_odom = compose(estimate.pose, invert(self._odom))
        if self._map_odom is None:
            return None
        return compose(self._map_odom, self._odom)

    def set_initial_pose(self, pose: np.ndarray, cov: np.ndarray) -> None:
        """An operator's "the chair is here" (rviz's 2D Pose Estimate): AMCL restarts around
        ``pose`` with covariance ``cov``, and the pose is that from now on."""
        pose = np.asarray(pose, dtype=float)
        self.amcl.set_initial_pose(pose, cov)
        self._map_odom = compose(pose, invert(self._odom))

    def display_particles(self) -> np.ndarray:
        """(k ≤ 200, 3) particles: an even stride through the set (deterministic, so logging does
        not consume the filter's random stream; weights are uniform after each resample)."""
        particles = self.amcl.particles
        n = particles.shape[0]
        if n <= MAX_DISPLAY_PARTICLES:
            return particles.copy()
        return particles[np.linspace(0, n - 1, MAX_DISPLAY_PARTICLES).round().astype(np.intp)].copy()

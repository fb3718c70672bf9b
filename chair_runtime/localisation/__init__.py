"""Localisation: laser odometry (odom → base_link) and AMCL on the laser map (map → odom)."""

from __future__ import annotations

from tandem.chair_runtime.localisation.amcl import Amcl, AmclEstimate, AmclParams
from tandem.chair_runtime.localisation.motion_model import sample_diff_drive
from tandem.chair_runtime.localisation.scan_matcher import ScanMatcher, ScanMatcherParams
from tandem.chair_runtime.localisation.sensor_model import LikelihoodField

__all__ = [
    "Amcl",
    "AmclEstimate",
    "AmclParams",
    "LikelihoodField",
    "ScanMatcher",
    "ScanMatcherParams",
    "sample_diff_drive",
]

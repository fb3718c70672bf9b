"""The one-shot GP assistance policy (paper section 4, SPEC §2.4)."""

from __future__ import annotations

from tandem.chair_runtime.policy.features import (
    FeatureOptions,
    InputScaling,
    extract_features,
    extract_features_batch,
)
from tandem.chair_runtime.policy.gp import GPPolicy, log_marginal_likelihood, squared_distances
from tandem.chair_runtime.policy.model_file import load_model, save_model
from tandem.chair_runtime.policy.policy import AssistancePolicy, CommandSmoother, ConfidenceOptions

__all__ = [
    "AssistancePolicy",
    "CommandSmoother",
    "ConfidenceOptions",
    "FeatureOptions",
    "GPPolicy",
    "InputScaling",
    "extract_features",
    "extract_features_batch",
    "load_model",
    "log_marginal_likelihood",
    "save_model",
    "squared_distances",
]

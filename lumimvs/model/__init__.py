"""The photometric feature transform: learned lighting patterns, the two-branch network, the E1 loss."""

from lumimvs.model.loss import e1_loss, pairwise_distances, regularizer, total_loss
from lumimvs.model.network import (
                                   FeatureNet,
                                   NetworkConfig,
                                   RigMismatchError,
                                   load_model,
                                   read_model_card,
                                   save_model,
                                   view_spec_from_angle,
)
from lumimvs.model.patterns import (
                                   PatternLayer,
                                   export_patterns,
                                   load_exported_patterns,
                                   multiplicative_noise,
                                   rebuild_measurements,
                                   split_patterns,
)

__all__ = [
    "FeatureNet", "NetworkConfig", "PatternLayer", "RigMismatchError", "e1_loss", "export_patterns",
    "load_exported_patterns", "load_model", "multiplicative_noise", "pairwise_distances", "read_model_card",
    "rebuild_measurements", "regularizer", "save_model", "split_patterns", "total_loss", "view_spec_from_angle",
]

"""Self-supervised adaptation of the feature network to one capture (``lumimvs reconstruct --adapt``).

A first reconstruction's confident fused points give real positive pairs (a point's measurements
in two views of this capture: its rig, material, shadows and noise) and real negatives (the other
points, near neighbours included). The network after its pattern layers (the photos are taken) is
fine-tuned on them with the E1 loss, mixed with generator pairs so that it does not forget; the
features are recomputed and the capture reconstructed again, for a few rounds.

``pairs``: confident correspondences; ``finetune``: the fine-tune loop; ``run``: rounds, records,
resume. Layout and rules: ``run``'s docstring and docs/formats.md.
"""

from lumimvs.adapt.config import AdaptConfig
from lumimvs.adapt.run import AdaptResult, adapt

__all__ = ["AdaptConfig", "AdaptResult", "adapt"]

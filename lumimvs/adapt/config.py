"""The settings of an adaptation (``lumimvs reconstruct --adapt``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from lumimvs.errors import LumimvsError


@dataclass
class AdaptConfig:
    """How confident correspondences are chosen and how the network is fine-tuned on them."""

    rounds: int = 1
    """Rounds of fine-tune -> features -> reconstruction (each starts from the previous round's
    reconstruction and weights); fewer are run when a round stops improving the held-out loss."""
    min_views: int = 3
    """A fused point is confident when at least this many views see it consistently."""
    depth_tolerance: float = 1.0
    """A view sees a point consistently when its depth map at the point's pixel is within this many
    pixel footprints (camera z / focal length) of the point's depth in that view."""
    max_view_angle: float = 75.0
    """Degrees: larger angles between the point's normal and the direction to the camera do not count
    (grazing pixels mix the surface with its surroundings)."""
    edge_radius: int = 2
    """The pixel's ``(2r + 1)^2`` window must lie in the mask and have depths everywhere (away from
    object and depth edges)..."""
    edge_slope: float = 3.0
    """... and no depth step: neighbouring depths within ``edge_slope`` footprints per pixel of the
    centre (a plane tilted up to ~70 degrees passes)."""
    max_points: int = 20000
    """At most this many confident points are used (a seeded subsample), to bound memory and time."""
    heldout_share: float = 0.2
    """Share of the confident points held out to measure the correspondence loss; chosen by spatial
    cells, so that held-out points are not the neighbours of training points."""
    heldout_cell: float = 5.0
    """Size (mm) of the cells that are held out together."""
    min_points: int = 200
    """Fewer training points than this (or fewer than ``min_points / 4`` held out): no adaptation,
    a warning, and the unadapted reconstruction stays the result."""
    k: int = 32
    """Capture points per batch (each seen in two of its consistent views)."""
    cluster_size: int = 4
    """Points per cluster of near neighbours in a batch: the negatives include points a few pixels away."""
    neighbour_radius: float = 6.0
    """Largest distance, in pixel footprints, of a cluster's neighbours from its anchor."""
    generator_k: int = 25
    """Generator pairs per step (``lumimvs.render.sampling``, drawn as the base model's training drew them); 0: none."""
    generator_weight: float = 1.0
    """Weight of the generator pairs' E1 loss next to the capture pairs' (so that the network does not forget)."""
    lam: float = 3.0
    """Weight of the combine layer's regulariser (the paper's training: 3)."""
    lr: float = 5e-5
    """Adam learning rate of the fine-tune (the base training: 1e-4)."""
    steps: int = 300
    """Most fine-tune steps per round."""
    eval_every: int = 25
    """Held-out loss every this many steps; the best weights are kept (and a checkpoint written)."""
    patience: int = 3
    """Stop a round's fine-tune after this many held-out evaluations without a new best."""
    heldout_batches: int = 16
    """Fixed held-out batches (of ``k`` points) the held-out loss averages."""
    min_improvement: float = 0.01
    """A round whose best held-out loss is not at least this share below its starting loss adapts
    nothing: its weights are not used and no further round is run."""
    seed: int = 0
    """Seed of the subsample, the held-out split, the batches and the training noise."""
    threads: int = 1
    """Torch threads of the fine-tune (its matrices are small: on a shared CPU one thread is fastest,
    and the same count keeps a resumed fine-tune exact)."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        """``LumimvsError`` naming the field of a value out of range."""
        ints = {"rounds": 1, "min_views": 2, "edge_radius": 0, "max_points": 2, "min_points": 2, "k": 2,
                "cluster_size": 1, "generator_k": 0, "steps": 1, "eval_every": 1, "patience": 1,
                "heldout_batches": 1, "seed": 0, "threads": 1}
        for name, lo in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise LumimvsError(f"AdaptConfig.{name}: must be an integer >= {lo}, got {v!r}")
        if self.cluster_size > self.k:
            raise LumimvsError(f"AdaptConfig.cluster_size: must be at most k = {self.k}, got {self.cluster_size}")
        positive = ("depth_tolerance", "edge_slope", "heldout_cell", "neighbour_radius", "lr")
        for name in positive + ("generator_weight", "lam", "min_improvement", "heldout_share", "max_view_angle"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v == v) or abs(v) == float("inf") \
                    or v < 0 or (name in positive and v == 0):
                raise LumimvsError(f"AdaptConfig.{name}: must be a finite number {'> 0' if name in positive else '>= 0'}, got {v!r}")
        if not 0 < self.heldout_share < 1:
            raise LumimvsError(f"AdaptConfig.heldout_share: must be in (0, 1), got {self.heldout_share!r}")
        if not 0 < self.max_view_angle <= 90:
            raise LumimvsError(f"AdaptConfig.max_view_angle: must be in (0, 90] degrees, got {self.max_view_angle!r}")

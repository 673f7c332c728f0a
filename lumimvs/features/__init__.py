"""Photos -> per-pixel feature maps (the learned transform + PCA, or a baseline image)."""

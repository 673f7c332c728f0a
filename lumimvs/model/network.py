"""The photometric feature transform's public names, in one place: the network (``FeatureNet``), its
shape (``NetworkConfig``), its MLPs as data (``MLPLayers``) and its files (``save_model``,
``load_model``, the model card).

The parts live in ``feature_net.py`` (the module), ``network_config.py``, ``mlp.py`` and
``model_files.py`` (the folder on disk); code that imports from ``lumimvs.model.network`` keeps
working. Nothing in the package imports this module from those parts, so it closes no cycle.
"""

from lumimvs.model.feature_net import NORM_EPS, FeatureNet, view_spec_from_angle
from lumimvs.model.mlp import MLPLayers
from lumimvs.model.model_files import (
    CARD_FILE,
    DEFAULT_MODEL_DIR,
    MODEL_FORMAT,
    MODEL_VERSION,
    WEIGHTS_FILE,
    RigMismatchError,
    load_model,
    read_model_card,
    resolve_model_dir,
    save_model,
)
from lumimvs.model.network_config import BRANCHES, NetworkConfig

__all__ = [
    "BRANCHES", "CARD_FILE", "DEFAULT_MODEL_DIR", "MODEL_FORMAT", "MODEL_VERSION", "NORM_EPS", "WEIGHTS_FILE",
    "FeatureNet", "MLPLayers", "NetworkConfig", "RigMismatchError", "load_model", "read_model_card",
    "resolve_model_dir", "save_model", "view_spec_from_angle",
]

"""Training tasks of the lightstage package (``lightstage``); the DiLiGenT-MV task reads a dataset,
so it lives in the datasets layer (``lumimvs.datasets.diligent_train``)."""

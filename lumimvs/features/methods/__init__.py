"""The built-in feature methods, one module each (``lumimvs.features.registry.BUILTIN`` lists them)."""

"""Interoperability: the numpy-only runtime and exported bundles, gymnasium environments and the
DRL baseline. Submodules are imported on demand (``runtime`` needs numpy alone)."""

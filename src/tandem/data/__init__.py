"""Demonstration datasets: writing expert episodes to HDF5, validating and reading them back."""

from tandem.data.demos import (
    FORMAT,
    MODES,
    VERSION,
    DatasetError,
    DemoDataset,
    DemoWriter,
    inspect,
    policy_sha256,
)

__all__ = ["FORMAT", "MODES", "VERSION", "DatasetError", "DemoDataset", "DemoWriter", "inspect", "policy_sha256"]

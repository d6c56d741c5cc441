"""Dataset readers and writers. Importing this package registers every reader."""

from radarslam.datasets import navtech as _navtech  # noqa: F401  (registers the Navtech readers)
from radarslam.datasets import rosbag as _rosbag  # noqa: F401  (registers the bag reader)
from radarslam.datasets.base import (
    REGISTRY,
    DatasetReader,
    DatasetSummary,
    StreamInfo,
    open_dataset,
)

__all__ = ["REGISTRY", "DatasetReader", "DatasetSummary", "StreamInfo", "open_dataset"]

"""radarslam: 2D SLAM for ground vehicles with an FMCW radar. Importing this package stays light."""

__version__ = "0.1.0"

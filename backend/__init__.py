"""GTSAM factor-graph back-end (the only package that imports gtsam)."""

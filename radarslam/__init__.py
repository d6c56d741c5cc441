"""radarslam: 2D SLAM for ground vehicles with an FMCW radar. Importing this package stays light.

Every process runs on one core: the pipeline's matrices are small, and a BLAS thread pool per
process spins against the other workers of a sweep (`radarslam dropout --workers 2`: estimators
17 s per unit with one BLAS thread, 39 s with the default two). Set the variables before the
first import of radarslam (or of numpy) to choose otherwise.
"""

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

__version__ = "0.1.0"

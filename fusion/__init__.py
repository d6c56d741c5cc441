"""EKF fallback and sensor-health supervision."""

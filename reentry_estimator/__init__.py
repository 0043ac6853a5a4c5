"""Real-time identification of re-entry aerodynamic coefficients (ratio-model EKF)."""

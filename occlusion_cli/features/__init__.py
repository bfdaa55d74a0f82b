"""Per-point features and covariance descriptors: normals, covariances, SPD maths."""

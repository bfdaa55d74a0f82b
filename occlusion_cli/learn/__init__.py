"""Learning on covariance descriptors: the SVM estimator, safe model files, datasets, evaluation."""

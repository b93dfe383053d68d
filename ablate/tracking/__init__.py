"""Tracking: the MLflow writer (the driver alone writes), the records contract, the results reader, published-results import."""

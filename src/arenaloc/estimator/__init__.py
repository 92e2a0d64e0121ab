"""The estimator: state layout, models, the streaming Estimator and the batch runner."""

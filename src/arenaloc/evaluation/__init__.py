"""Evaluation against ground truth: metrics (pure), and plots and reports at the edge."""

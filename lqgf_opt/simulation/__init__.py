"""Running policies: baseline and linear policies, the Monte Carlo engine and
the exact (covariance-propagation) evaluator.
"""

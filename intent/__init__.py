"""Streaming perception and decision: Kalman filter, handover-vs-place recognizer, coupling gate
and the per-sample follower pipeline. Imports only numpy, scipy, scikit-learn, filterpy and
``dynamics``.
"""

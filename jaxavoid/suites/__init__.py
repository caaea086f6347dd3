"""Graded scenario families and named, versioned benchmark suites. Above ``model``, beside ``recorded``."""

"""Learning: environments over the closed loop's own step functions, and training. Above ``sim``."""

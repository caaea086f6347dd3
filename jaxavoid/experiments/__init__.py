"""Experiments on the closed loop: the paper's comparison, sweeps, samplers, sensitivity indices, tuning,
objectives, gradient checks, statistics and storage. Loaded on first use (pandas, pyarrow, optax, SALib, tqdm)."""

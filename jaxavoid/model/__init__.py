"""The paper's model: parameters, path and sub-target (eq 1–7), bicycle model (eq 8–9, 11), obstacles (eq 10),
reward (eq 12–17), scenarios and metrics. Imports only ``core``."""

"""The bottom layer: geometry with safe singular points, host validation, pytrees, JAX configuration, device
meshes and the planner-name registry. Imports nothing else of jaxavoid."""

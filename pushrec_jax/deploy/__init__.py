"""What goes to the robot: the `.npz` export (export) and the NumPy-only runtime (runtime).
Neither imports JAX when only loading and running an export."""

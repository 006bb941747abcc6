"""pushrec_jax: learned full-body push recovery for a DARwIn-HP-class humanoid on MJX."""

from pushrec_jax import jaxsetup as _jaxsetup

# Before any JAX backend starts (this imports no JAX: the robot runtime must not need it).
_jaxsetup.guard_cpu_thread_pool()

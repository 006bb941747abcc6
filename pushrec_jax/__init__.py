"""pushrec_jax: learned full-body push recovery for a DARwIn-HP-class humanoid on MJX."""

from pushrec_jax.jaxsetup import guard_cpu_thread_pool as _guard

_guard()  # before any JAX backend starts: see jaxsetup's docstring

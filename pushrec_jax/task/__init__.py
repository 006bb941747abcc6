"""The push-recovery task: a Brax environment (env) and batched push trials and stability
regions over it (trial)."""

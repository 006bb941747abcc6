"""The unsimplified high level: an MLP from the continuous state S (eq. 8) to the continuous
action A (eq. 9), as Brax's PPO trains it (`experiments/train_ppo.py`).

    a = tanh(loc),  loc = first 6 outputs of  W_L · σ(… σ(W_1 · (S − μ) / s + b_1) …) + b_L

with σ = SiLU (x · sigmoid(x), Brax's default), μ, s the observation normaliser's running
mean and standard deviation, and a in [-1, 1]^6 scaled by the recovery limits into
(p_aux, θ_target, x_capture) (`env.scale_action`). This is the deterministic policy
(the mode of Brax's tanh-Gaussian), the one that is evaluated and exported.

`MLPPolicy` is a pytree: `trial.run` / `trial.evaluate` / `trial.stability_region` take it
where they take a `policy.TableParams`, so both kinds face the same trials. The NumPy twin for
the robot is `runtime.MLP`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

ACTION_SIZE = 6


class MLPPolicy(NamedTuple):
    obs_mean: jnp.ndarray    # (obs,) normaliser mean
    obs_std: jnp.ndarray     # (obs,) normaliser standard deviation (> 0)
    weights: tuple           # ((in, h1), (h1, h2), ..., (h_L-1, out)) kernels
    biases: tuple            # ((h1,), ..., (out,))


def normalised_action(p: MLPPolicy, obs) -> jnp.ndarray:
    """[-1, 1]^6 from the observation vector S."""
    x = (jnp.asarray(obs, jnp.float32) - p.obs_mean) / p.obs_std
    n = len(p.weights)
    for i, (w, b) in enumerate(zip(p.weights, p.biases)):
        x = x @ w + b
        if i < n - 1:
            x = jax.nn.silu(x)
    return jnp.tanh(x[..., :ACTION_SIZE])


def from_brax(normalizer_params, policy_params) -> MLPPolicy:
    """The deterministic policy of a Brax PPO run: its observation normaliser
    (`running_statistics` state, or None) and the policy network's flax params."""
    tree = policy_params.get("params", policy_params)
    dense = _dense_layers(tree)
    if not dense:
        raise ValueError("from_brax: no Dense layers (kernel / bias) in the policy params")
    w = tuple(jnp.asarray(d["kernel"], jnp.float32) for d in dense)
    b = tuple(jnp.asarray(d["bias"], jnp.float32) for d in dense)
    n_obs = w[0].shape[0]
    if normalizer_params is None:
        mean, std = jnp.zeros(n_obs, jnp.float32), jnp.ones(n_obs, jnp.float32)
    else:
        mean = jnp.asarray(normalizer_params.mean, jnp.float32)
        std = jnp.asarray(normalizer_params.std, jnp.float32)
    return MLPPolicy(mean, std, w, b)


def _dense_layers(tree) -> list:
    """Dense layers in order: flax names them hidden_0 .. hidden_N (Brax's MLP)."""
    if isinstance(tree, dict) and "kernel" in tree and "bias" in tree:
        return [tree]
    out = []
    if isinstance(tree, dict):
        def order(k):
            tail = k.rsplit("_", 1)[-1]
            return (0, int(tail), k) if tail.isdigit() else (1, 0, k)
        for k in sorted(tree, key=order):
            out += _dense_layers(tree[k])
    return out


def n_params(p: MLPPolicy) -> int:
    return int(sum(np.size(w) + np.size(b) for w, b in zip(p.weights, p.biases)))

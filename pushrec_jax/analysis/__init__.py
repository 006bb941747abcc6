"""Research code the probes in experiments/analysis/ use: the LIPM capture bounds
(capturability) and the per-push search (oracle). Nothing in the product imports it."""

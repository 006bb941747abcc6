"""Training: the evolution strategy (es), the trainer and its run folder (train), Brax PPO
(ppo), and checkpoints (checkpoint)."""

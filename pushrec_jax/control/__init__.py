"""The controller: the LIPM maths (lipm), the periodic walk (walk), the ankle / hip / step
strategies (recovery), the high-level table (policy) or an MLP (mlp), and the closed loop
of walk, physics and sensors (rollout)."""

"""The simulated robot: its description and MJCF (robot), leg kinematics, the servo law and
one physics step (physics), and the sensors the high level reads (sensors)."""

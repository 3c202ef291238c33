"""The arm's pure maths: the model, kinematics, IK, time laws, joint and line trajectories
(numpy and ruckig only; tests/test_layers.py checks it)."""

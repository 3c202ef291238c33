"""The twin's pybullet world: the arm loaded one way, the shadow that checks clearances and
plans."""

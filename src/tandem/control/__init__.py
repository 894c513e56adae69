"""Controllers that turn end-effector targets into joint torques."""

"""The soft arm's kinematics and learning: PCC model, Jacobian, IK, tendons, bellows, networks."""

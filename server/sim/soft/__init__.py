"""The simulated soft arm: Kirchhoff rod statics, tendon and pneumatic actuators, pose camera."""

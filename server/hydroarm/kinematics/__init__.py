"""Pure, vectorised kinematics: DH chains, rotations, closed-form IK."""

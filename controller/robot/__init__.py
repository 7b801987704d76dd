"""The robot description (URDF) and the Pinocchio robot model."""

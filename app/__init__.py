"""cagenet: caging grasps for a four-pin gripper from one silhouette (Su et al., Neurocomputing 2019)."""

__version__ = "0.1.0"

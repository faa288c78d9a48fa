"""Validation against other systems: the authors' Webots logs (reference, fidelity) and the URDF fuzzer (urdf_fuzz)."""

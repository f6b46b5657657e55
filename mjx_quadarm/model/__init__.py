"""The 10-DOF Lagrangian model (paper section 3, SPEC sections 2-4), pure JAX: parameters with
units (``params``), rotations and forward kinematics (``kinematics``), M, C, G, B and forward
dynamics (``dynamics``), and what the model is meant for (``limits``).
"""

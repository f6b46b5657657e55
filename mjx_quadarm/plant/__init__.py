"""The simulated vehicle (SPEC section 3): MJCF of the tendon and rigid plants (``mjcf``, example
models in ``models/``), the MJX plant (``mjx_plant.Plant``), rotors and joint actuators
(``actuators``), the 10-DOF measurement of an MJX state (``measurement``), and the mujoco /
mujoco-mjx release check (``versions``, ``_mjx``).
"""

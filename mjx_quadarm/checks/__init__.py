"""Checks of the model and the plants (``quadarm validate``): ``validation`` (the model's terms
against MuJoCo's and an independent Lagrangian's, the controllers' identities, the plants' maps)
and ``plant_agreement`` (the model plant against the rigid MJX plant in closed loop).
"""

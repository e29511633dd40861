"""Identification: a motor/clutch pair's config from a recorded run, on the model's own equations.

* ``excitation``: the scenario section ``excitation:`` and the loop that runs it (a low-bandwidth motor
  speed loop with added torque and clutch-current excitation, all in fractions of the pair's limits), in
  the controller service (``hil run --scenario identify``) and offline (``hil simulate``).
"""

"""The package's choice lists, each declared once: scene files, the Python API, the nodes'
parameters and their --help all take them from here."""

# Integrators of the step (integrators.py): 'auto' picks symplectic sub-steps when few
# suffice, the implicit step otherwise.
INTEGRATORS = ('auto', 'symplectic', 'implicit')

# The `rings` value that asks for the ring count to be chosen each step from the contact's
# reach (ring_choice.py): a scene's `rings: auto`, the simulation node's `rings` parameter.
AUTO_RINGS = -2

# What the contact holds (contacts.py): 'node' the nearest node on its normal line (the
# paper's contact), 'point' the surface point under the tip, shared by its triangle's nodes.
CONTACTS = ('node', 'point')

# What the device driver renders each tick (devices/hand.py): 'local' the last local force
# model at the device's position now, 'echo' the last wrench as it came.
FORCE_MODES = ('local', 'echo')

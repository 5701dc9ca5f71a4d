# The paper's Figure 12: a triangulated hemisphere pressed at its pole.
scene:
  name: hemisphere
  geometry: {type: hemisphere, subdivisions: 3, radius: 0.15}   # L about 20 mm
  origin: [0.0, 0.0, 0.0]          # [m] pole at the origin, centre at (0, 0, -radius)
  tissue: paper_default
  contact_node: 0                  # the pole (valence 5)
  calibration_samples: 4           # also check the table at 3 nodes spread over the dome
  rings: 2
  integrator: auto
  contact: point                   # the surface point under the tip is held: slides without steps
  time_step: 0.001
  outputs: {mesh: true}
  device:
    trajectory: sweep              # across the pole: the contact moves
    depth: 0.006

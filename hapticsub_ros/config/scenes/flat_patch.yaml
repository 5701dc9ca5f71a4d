# The paper's regular equilateral triangular mesh (Figure 4), pressed at its centre node.
scene:
  name: flat_patch
  geometry: {type: flat_patch, rings: 6, element_size: 0.03}   # L = 30 mm as in the paper
  origin: [0.0, 0.0, 0.0]          # [m] in stylus_base
  tissue: paper_default
  contact_node: 0                  # calibration node (the centre)
  calibration_samples: 4           # check the table at 3 more nodes spread over the patch
  rings: 2                         # 2-ring haptic subdivision
  integrator: auto
  contact: point                   # the surface point under the tip is held: slides without steps
  time_step: 0.001                 # [s] 1 kHz haptic rate
  outputs: {mesh: true}
  device:
    trajectory: press              # press-hold-release at the centre
    depth: 0.015                   # [m] x/L = 0.5

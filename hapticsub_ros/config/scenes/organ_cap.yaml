# A loaded mesh: the top of an ellipsoid (config/meshes/organ_cap.obj, metres), curvature
# varying over the surface. Its table is calibrated at the top node; calibration also checks
# the table at `calibration_samples` nodes spread over the surface and reports the error.
scene:
  name: organ_cap
  geometry: {type: mesh_file, file: ../meshes/organ_cap.obj, scale: 1.0}
  origin: [0.0, 0.0, 0.0]
  tissue: paper_default
  contact_node: 3                  # the top, at the origin
  calibration_samples: 4
  rings: 2
  integrator: auto
  contact: point                   # the surface point under the tip is held: slides without steps
  time_step: 0.001
  outputs: {mesh: true}
  device: {trajectory: press, depth: 0.006}

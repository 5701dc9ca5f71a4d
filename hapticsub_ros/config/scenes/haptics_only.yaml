# The flat patch with only what a force-feedback loop needs: no subdivision, no mesh output.
scene:
  name: haptics_only
  geometry: {type: flat_patch, rings: 6, element_size: 0.03}
  tissue: paper_default
  contact_node: 0
  rings: 0
  integrator: auto
  contact: point                   # the surface point under the tip is held: slides without steps
  time_step: 0.001
  outputs: {mesh: false}
  device: {trajectory: press, depth: 0.015}

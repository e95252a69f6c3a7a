# A glass-fibre strip as a user measures it (docs/your-rig.md, step 1): 0.8 m x 30 mm x 3.6 mm,
# E 35 GPa (a handbook value for a unidirectional glass-fibre laminate), 1900 kg/m^3, the strain
# gauge 0.2 m from the hub, on a small direct drive. The dynamic keys (hub inertia, damping,
# friction, drive calibration) are the defaults: flexlink-identify finds them.
link:
  length: 0.8
  young_modulus: 35.0e+9
  flexural_stiffness: 4.082       # E a b^3 / 12 = 35e9 * 0.03 * 0.0036^3 / 12
  width: 0.03
  thickness: 0.0036
  mass_per_length: 0.2052         # 1900 * 0.03 * 0.0036
  sensor_position: 0.2
  rayleigh_alpha: 0.45
  rayleigh_beta: 4.2e-05
  n_elements: 4
  hub_inertia: 0.005
  gravity: 9.81
  mounting: below
  torque_limit: 2.0               # holding +-25 deg takes m g l^2 / 2 sin 25 deg = 0.27 N m
  strain_gauge_gain: 5000.0

link:
  length: 1.5
  young_modulus: 230000000000.0
  flexural_stiffness: 191.67
  width: 0.01
  thickness: 0.01
  mass_per_length: 0.788
  sensor_position: 0.75
  rayleigh_alpha: 0.45
  rayleigh_beta: 4.2e-05
  n_elements: 4
  hub_inertia: 0.005
  gravity: 9.81
  mounting: below
  torque_limit: 10.0
  strain_gauge_gain: 5000.0

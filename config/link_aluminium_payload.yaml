# An example of a user's rig (not the paper's): a 1.0 m x 20 mm x 3 mm aluminium strip
# (E 70 GPa, 2700 kg/m^3) on a small direct-drive motor, carrying a 50 g payload at its tip.
# The friction and drive-calibration values are illustrative, of the size identification finds
# on such rigs; replace them with the output of flexlink-identify (docs/your-rig.md).
link:
  length: 1.0
  young_modulus: 70.0e+9
  flexural_stiffness: 3.15        # E a b^3 / 12 = 70e9 * 0.02 * 0.003^3 / 12
  width: 0.02
  thickness: 0.003
  mass_per_length: 0.162          # 2700 * 0.02 * 0.003
  sensor_position: 0.25
  rayleigh_alpha: 0.3
  rayleigh_beta: 2.0e-4
  n_elements: 4
  hub_inertia: 0.002
  gravity: 9.81
  mounting: below
  torque_limit: 2.0               # holding +-25 deg takes (m l^2 / 2 + m_t l) g sin 25 deg = 0.54 N m
  strain_gauge_gain: 5000.0
  hub_viscous_friction: 0.01
  hub_coulomb_friction: 0.02
  hub_coulomb_velocity: 0.01
  tip_mass: 0.05
  tip_inertia: 1.0e-6
  torque_gain: 0.97
  torque_offset: 0.01

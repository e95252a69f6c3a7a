# Relative intervals (fractions of the nominal value) for flexlink-experiment --monte-carlo and
# flexlink-tune: the spread a careful identification leaves (docs/your-rig.md).
uncertainty:
  flexural_stiffness: [-0.05, 0.05]
  rayleigh_alpha: [-0.2, 0.2]
  rayleigh_beta: [-0.2, 0.2]
  hub_inertia: [-0.1, 0.1]

# The paper's Table 1 case (6-DOF re-entry, with gravity), in SI units.
#
# Conversions use exact factors (reentry_estimator/core/units.py): 1 ft = 0.3048 m, 1 lbf =
# 4.4482216152605 N, 1 slug = 1 lbf s^2/ft = 14.593902937206364 kg. Values that are not exact
# decimals are given to 17 significant digits (exact to the double); test/test_core_case.py
# recomputes every one of them from the imperial table.
/**:
  ros__parameters:
    vehicle:
      diameter: 0.381                    # m: d = 1.25 ft
      reference_area: 0.11399203008      # m^2: S = 1.227 ft^2
      mass: 116.75122349765091           # kg: m = 8.0 slug
      ixx: 2.0337269224971006            # kg m^2: I_x = 1.5 slug ft^2
      iyy: 27.116358966628006            # kg m^2: I = 20.0 slug ft^2 (I_y = I_z)
    aero:                                # the truth's coefficients (dimensionless, per rad)
      cx: -0.06                          # axial force coefficient
      cn_alpha: 4.0                      # per rad: normal force slope
      cm_alpha: -0.7                     # per rad: static moment slope
      cm_q: -20.0                        # per rad: damping moment
      cl: 0.0                            # roll moment coefficient
      cm_0: 0.0                          # trim moment about the body y axis (body-fixed)
      cm_alpha3: 0.0                     # per rad^3: Cm = Cm_alpha eta + Cm_alpha3 eta^3
      cx_per_mach: 0.0                   # per Mach: Cx(M) = cx + this (M - M0), M = V / a(h) with a from the
                                         # 1976 atmosphere whatever gives the density, M0 the initial state's
                                         # (aero.* hold at the start)
      cn_alpha_per_mach: 0.0             # per rad per Mach: CN_alpha(M) = cn_alpha + this (M - M0)
      cm_alpha_per_mach: 0.0             # per rad per Mach: Cm_alpha(M) = cm_alpha + this (M - M0)
      cm_q_per_mach: 0.0                 # per Mach: Cm_q(M) = cm_q + this (M - M0)
      cl_per_mach: 0.0                   # per Mach: Cl(M) = cl + this (M - M0)
      cx_walk: 0.0                       # 1/s: density q of a random walk added to Cx (what the filter's
                                         # process_noise.cx models): increments N(0, q h) at the truth's RK4
                                         # steps h = sampling.truth_step, linear between, drawn from noise.seed
      cn_alpha_walk: 0.0                 # 1/(rad^2 s): the same for CN_alpha
      cm_alpha_walk: 0.0                 # 1/(rad^2 s): the same for Cm_alpha
      cm_q_walk: 0.0                     # 1/(rad^2 s): the same for Cm_q
      cl_walk: 0.0                       # 1/s: the same for Cl
      cm_0_walk: 0.0                     # 1/s: the same for Cm_0
      cm_alpha3_walk: 0.0                # 1/(rad^6 s): the same for Cm_alpha3
    environment:
      gravity: 9.8066352                 # m/s^2: g = 32.174 ft/s^2
      atmosphere: kelsey                 # Eq. 7 ('us1976': U.S. Standard Atmosphere 1976)
    initial:                             # body FRD velocity and rates, 3-2-1 Euler angles
      u: 3657.6                          # m/s: 12,000 ft/s
      v: 0.0                             # m/s
      w: 63.843408                       # m/s: 209.46 ft/s (alpha = 1.0 deg)
      p: 10.0                            # rad/s: roll rate
      q: 0.0                             # rad/s: pitch rate
      r: 0.0                             # rad/s: yaw rate
      phi: 0.0                           # rad: roll
      theta: -0.5                        # rad: pitch
      psi: 0.0                           # rad: yaw
      altitude: 30480.0                  # m: z = -100,000 ft (z down)
    sampling:
      dt: 0.02                           # s: the paper's Dt
      duration: 2.0                      # s: "a flight trajectory section of about 2 s"
      truth_step: 0.001                  # s: RK4 step of the truth, independent of dt
    noise:                               # 1-sigma, Gaussian, from the seeded generator
      velocity: 0.963168                 # m/s: u v w: 3.16 ft/s
      rate: 0.1                          # rad/s: p q r
      altitude: 0.0                      # m: h for the K-model: noise-free, as in the paper
      specific_force: 0.05               # m/s^2: per accelerometer axis (~5 mg, tactical grade); A =
                                         # hypot(a_y, a_z) of the noisy axes. The paper's A is noise-free: the
                                         # paper command and Table 2 bags use 0
      specific_force_bias: [0.0, 0.0, 0.0]   # m/s^2: constant accelerometer bias a_x a_y a_z
      seed: 1                            # of the noise generator

# Estimator defaults: the paper's filter for Table 1, in SI units. The vehicle constants (vehicle.*)
# come from the case file (config/table1.yaml); pass both.
/**:
  ros__parameters:
    known:                               # a priori coefficients: taken as known (Eq. 2 / Eq. 14) unless
                                         # estimator.parameters lists them, then the initial estimate
      cx: -0.06                          # axial force coefficient
      cn_alpha: 4.0                      # per rad: the filter's CN_alpha (Table 3 varies it); only turns
                                         # ratios into coefficients when the ratio model estimates cx
      cm_q: -20.0                        # per rad: damping moment
      cl: 0.0                            # where cl is not estimated (estimated, it starts from
                                         # initial_estimate.cl): a body of revolution rolls freely
      cm_0: 0.0                          # trim moment fixed in the body about its y axis
      cm_alpha3: 0.0                     # per rad^3: Cm = Cm_alpha eta + Cm_alpha3 eta^3
      gravity: 9.8066352                 # m/s^2: 32.174 ft/s^2, flight form with gravity: attitude
    estimator:
      form: flight                       # 'flight': gravity, accelerometers as sensors, process noise,
                                         # consistency-checked convergence (core/flight_models.py); 'paper':
                                         # Eqs. 2-7 / 14-19 exactly, as in Tables 2 and 3
      model: ratio                       # 'ratio' (Eqs. 14-19) or 'kelsey' (K-model, Eqs. 2-7)
      parameters: [cx, cl, cm_alpha, cm_q, bias_ax, bias_ay, bias_az]   # flight form: what the filter
                                         # estimates, of cx cl cm_alpha cm_q cm_0 cm_alpha3 (ratios over
                                         # CN_alpha in the ratio model) and the accelerometer biases bias_ax
                                         # bias_ay bias_az; the rest are known.* (cm_alpha is always
                                         # estimated). The paper form is Eq. 21
      measurements: velocity             # flight form: 'velocity' (u v w and the IMU, Eq. 20's h) or 'imu'
                                         # (the IMU alone, h = [a_x a_y a_z p q r]: the paper's closing model;
                                         # u v w start from the entry state initial.* with initial_sigma.u/v/w,
                                         # as tracked before the flight)
      atmosphere: kelsey                 # the K-model's density law: 'kelsey' is Eq. 7
      gravity: attitude                  # flight form: 'attitude' (roll and pitch carried by the filter, or
                                         # measured by Imu.orientation) or 'neglect'
      initial_estimate:                  # one initial sigma off the truth (coefficient form)
        state: case                      # u v w p q r phi theta: 'case' (initial.* of the case file, the true
                                         # initial state) or 'first_sample' (measured)
        phi: 0.0                         # rad: roll with 'first_sample' and no IMU orientation
        theta: -0.5                      # rad: pitch with 'first_sample' and no IMU orientation
        cl: 0.1                          # Cl
        cm_alpha: -0.435                 # per rad: Cm_alpha
      initial_sigma:                     # Table 1, nominal standard deviations
        u: 4.309872                      # m/s: 14.14 ft/s
        v: 3.048                         # m/s: 10.0 ft/s
        w: 3.048                         # m/s: 10.0 ft/s
        p: 0.707                         # rad/s: p
        q: 0.707                         # rad/s: q
        r: 0.707                         # rad/s: r
        cl: 0.1                          # Cl
        cm_alpha: 0.265                  # per rad: Cm_alpha
        cx: 0.012                        # 20% of known.cx: a prediction's typical error
        cm_q: 5.0                        # per rad: 25%, damping derivatives are the least certain
        cm_0: 0.002                      # a 1 mm CG offset on this body gives ~2e-4
        cm_alpha3: 20.0                  # per rad^3: 1% of Cm_alpha at 1 deg of incidence
        bias: 0.1                        # m/s^2: 10 mg per accelerometer axis, turn-on bias
        phi: 0.0174533                   # rad: 1 deg; flight form with gravity: attitude
        theta: 0.0174533                 # rad: 1 deg, as phi
        ln_g: 0.0                        # ln G, G = qbar S CN_alpha / m, beyond what the first sample's
                                         # accelerations and velocity leave (added to it): Eq. 10 is exact
                                         # within the model, so nothing; a real vehicle's departures from it (a
                                         # normal force not linear in incidence) belong here
        ln_g_rate: 1.0                   # 1/s: d ln G / dt
      measurement_sigma:                 # R: Table 1 measurement noise
        velocity: 0.963168               # m/s: 3.16 ft/s
        rate: 0.1                        # rad/s: p q r
        specific_force: 0.05             # m/s^2: per accelerometer axis (flight-form ratio model)
        attitude: 0.0174533              # rad: an Imu.orientation that carries no covariance
      # Flight form: white-noise spectral densities of what each state's model leaves out. Against a
      # flat-earth rigid-body truth that is only the discretisation: RK4 at Dt = 0.02 s on a 10
      # rad/s coning leaves ~(p Dt)^5/120 of the 64 m/s lateral velocity per step, 1.7e-4 m/s, i.e.
      # (1.7e-4)^2 / Dt = 1.4e-6 m^2/s^3; of the ~0.5 rad/s q, r swing, 1.3e-6 rad/s, 1e-10
      # rad^2/s^3; the Euler kinematics are exact. ln G is carried at constant rate: what that
      # leaves out is d2 ln G/dt2, -0.07 to -0.05 /s^2 measured on this descent (Eq. 7's curvature
      # d2 ln rho/dh2 h'^2, h' = -1.76 km/s), held over ~1 s: 0.07^2 * 1 s = 5e-3 /s^3. The
      # coefficients are constant over the 2 s arc, not over a descent: Mach, Reynolds and
      # rarefaction move them by ~1% in a few minutes, a random walk of 3.2e-5 /rad/sqrt(s) for
      # Cm_alpha (0.045% in 100 s, 1% in 1.5 h at most) and 3.2e-7 /sqrt(s) for Cl. That also gives
      # the filter a finite memory: over a long run its sigma levels off instead of shrinking below
      # the model errors. A real flight leaves out more (Earth rotation, wind): raise these to what
      # yours leaves out.
      process_noise:
        velocity: 1.4e-06                # m^2/s^3: u v w
        rate: 1.0e-10                    # rad^2/s^3: p q r
        attitude: 1.0e-10                # rad^2/s: phi theta
        ln_g: 0.0                        # 1/s: ln G
        ln_g_rate: 0.005                 # 1/s^3: d ln G / dt
        cl: 1.0e-13                      # 1/s: Cl
        cm_alpha: 1.0e-09                # 1/(rad^2 s): Cm_alpha
        cx: 7.5e-12                      # 1/s: the same 4.6e-5 relative per sqrt(s) as cm_alpha
        cm_q: 8.4e-07                    # 1/(rad^2 s): the same
        cm_0: 0.0                        # 1/s: a trim offset does not drift
        cm_alpha3: 0.0                   # 1/(rad^6 s): Cm_alpha3
      bias_instability:                  # each accelerometer bias is a random walk of density
        value: 0.001                     # m/s^2: 0.1 mg, tactical grade, reached ...
        time: 100.0                      # s: ... over this time: q = value^2 / time
      identified_fraction: 0.5           # a parameter is 'identified' once its sigma is below this fraction of
                                         # its prior: the data then hold at least three times the prior's
                                         # information
      output_error_prior: true           # identify and --method output-error: the initial estimate and sigma
                                         # of the parameters are a priori information in the fit (the filter's
                                         # prior), its bounds the posterior's; false: the likelihood alone
      eta_floor: 0.0002                  # rad: paper form: regularises A/eta where eta -> 0 (core/models.py)
      substeps: 4                        # RK4 steps per sample interval (one leaves a +0.05% bias in Cm_alpha
                                         # on the 10 rad/s coning; the paper form uses 1)
      excitation_quantile: 0.99          # flight form: Cm_alpha is held while the incidence is not resolved
                                         # from zero at this chi-square(2) level
      jump_false_alarm: 1.0e-09          # flight form: an update whose NIS a consistent filter exceeds with
                                         # this probability is an outlier (rejected, counted); twice in a row
                                         # the state jumped (a looped replay, a gap): the states restart, the
                                         # parameters stay
      consistency:                       # windowed NIS and mean whitened innovation, each against a chi-square
                                         # quantile
        window: 20                       # samples: of the windowed mean NIS and mean innovation
        quantile: 0.999                  # of the windowed NIS's chi-square (summed dof): above, inconsistent
                                         # (ERROR), never 'converged'
        mean_quantile: 0.999             # of the windowed mean whitened innovation's chi-square (a dof per
                                         # channel): above, inconsistent (ERROR), never 'converged'; each
                                         # test's false alarm per window 1 - its quantile
      convergence:                       # paper form: running mean of |eps_k| / initial sigma of Cm_alpha
        window: 10                       # samples: of the running mean of |eps_k|
        threshold: 0.007                 # chosen on group 1 of Table 2, then fixed
        relative_sigma: 0.01             # flight form: converged once sigma(Cm_alpha) <= 1% of |Cm_alpha|
                                         # while the filter is consistent (a precision requirement)
      input:                             # joining the input topics into samples (core/assembler.py)
        tolerance: 0.0001                # s: stamps this close belong to one sample
        reorder: 0.1                     # s: how far a topic's messages may arrive out of order
        timeout: 60.0                    # s: of data time a sample may wait for a silent input topic: the
                                         # bound on what waits, far beyond any delay in transit
        backward_jump: 0.5               # s: (25 samples at Dt = 0.02 s; several Dt of any stream): an input
                                         # this far from its topic's newest is one outlier (dropped, counted
                                         # 'stamp') unless the topic's next input continues it; then, this much
                                         # older than the last sample, time went back: a new run
    estimator_node:                      # ROS-only settings of the estimator node
      timer_period: 0.02                 # s: of wall time between filter ticks (steady clock, under
                                         # use_sim_time too: a tick takes all that has arrived)
      frame_id: base_link_frd            # body FRD axes of the published state (REP 147)
      qos_depth: 1000                    # input and output history depth (reliable)
      qos_reliability: reliable          # input reliability: 'reliable' or 'best_effort'
      measurement_sigma_source: parameters   # R from 'parameters' or from the 'messages' covariances
      reset_keeps_parameters: true       # ~/reset restarts the states from the next sample and keeps the
                                         # parameters' estimates (flight form); false: all anew
      velocity_type: TwistWithCovarianceStamped   # the 'velocity' topic's type: that, TwistStamped or Odometry
                                         # (its body-frame twist, REP 105)
      diagnostics:
        period: 1.0                      # s: of wall time between /diagnostics messages
        stale_timeout: 0.5               # s: of wall time without a new sample: inputs stale; with no input at
                                         # all over two timer ticks, what waits is given up

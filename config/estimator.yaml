# Estimator defaults: the paper's filter for Table 1, in SI units.
# The vehicle constants (vehicle.*) come from the case file (config/table1.yaml); pass both.
/**:
  ros__parameters:
    known:                               # coefficients the filter takes as known (Eq. 2 / Eq. 14)
      cx: -0.06
      cn_alpha: 4.0                      # the filter's CN_alpha (Table 3 varies it)
      cm_q: -20.0
    estimator:
      model: ratio                       # 'ratio' (Eqs. 14-19) or 'kelsey' (K-model, Eqs. 2-7)
      atmosphere: kelsey                 # the K-model's density law: 'kelsey' is Eq. 7
      initial_estimate:                  # one initial sigma off the truth (coefficient form)
        state: case                      # u v w p q r: 'case' (initial.* of the case file, the
                                         # paper's true initial state) or 'first_sample' (measured)
        cl: 0.1
        cm_alpha: -0.435
      initial_sigma:                     # Table 1, nominal standard deviations
        u: 4.309872                      # 14.14 ft/s
        v: 3.048                         # 10.0 ft/s
        w: 3.048                         # 10.0 ft/s
        p: 0.707                         # rad/s
        q: 0.707
        r: 0.707
        cl: 0.1
        cm_alpha: 0.265                  # per rad
      measurement_sigma:                 # R: Table 1 measurement noise
        velocity: 0.963168               # 3.16 ft/s
        rate: 0.1                        # rad/s
      process_noise:                     # Q spectral densities (zero: the paper's filter)
        state: 0.0
        parameter: 0.0
      eta_floor: 0.0002                  # rad; regularises A/eta where eta -> 0 (see core/models.py)
      substeps: 1                        # RK4 steps per sample interval
      convergence:                       # running mean of |eps_k| / initial sigma of Cm_alpha
        window: 10                       # samples
        threshold: 0.007                 # chosen on group 1 of Table 2, then fixed
      input:                             # joining the input topics into samples (core/assembler.py)
        tolerance: 0.0001                # s: stamps this close belong to one sample
        reorder: 0.1                     # s: how far a topic's messages may arrive out of order
        timeout: 5.0                     # s of data time a sample may wait for a silent input topic
        backward_jump: 0.5               # s: an input this much older than the last sample resets
    estimator_node:                      # ROS-only settings of the estimator node
      timer_period: 0.02                 # s (node clock; sim time under use_sim_time)
      frame_id: base_link_frd            # body FRD axes of the published state (REP 147)
      qos_depth: 1000                    # input and output history depth (reliable)
      qos_reliability: reliable          # input reliability: 'reliable' or 'best_effort'
      measurement_sigma_source: parameters   # R from 'parameters' or from the 'messages' covariances
      diagnostics:
        period: 1.0                      # s between /diagnostics messages (node clock)
        stale_timeout: 0.5               # s without a new sample before inputs count as stale
        nis_window: 10                   # samples in the running mean of the normalised innovation
        nis_limit: 100.0                 # mean NIS above this: diverged (consistent: about 6)

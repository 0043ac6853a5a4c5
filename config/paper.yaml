# The paper's numerical experiments: Table 2's seven groups and Table 3's filter CN_alpha values.
# Each group changes one thing of the Table 1 case (config/table1.yaml) and of the estimator
# defaults (config/estimator.yaml): the sample interval, the measurement noise variance R (both in
# the simulated data and in the filter), or the initial covariance P0.
/**:
  ros__parameters:
    table2:
      group1: {case: "Dt = 0.02", dt: 0.02, noise_variance: 1.0, p0: 1.0}
      group2: {case: "Dt = 0.01", dt: 0.01, noise_variance: 1.0, p0: 1.0}
      group3: {case: "Dt = 0.03", dt: 0.03, noise_variance: 1.0, p0: 1.0}
      group4: {case: "0.5 R", dt: 0.02, noise_variance: 0.5, p0: 1.0}
      group5: {case: "2.0 R", dt: 0.02, noise_variance: 2.0, p0: 1.0}
      group6: {case: "0.5 P0", dt: 0.02, noise_variance: 1.0, p0: 0.5}
      group7: {case: "2.0 P0", dt: 0.02, noise_variance: 1.0, p0: 2.0}
    table3:
      cn_alpha: [4.0, 4.4, 6.4]          # per rad: CN_alpha in the filter; the truth keeps aero.cn_alpha
    # The paper's form of the filter and of the data: its models exactly (no gravity, A as an exact
    # input, one RK4 step per sample, the eps rule) and its noise-free A (Fig. 3).
    estimator:
      form: paper
      substeps: 1
    noise:
      specific_force: 0.0

/**:
  ros__parameters:
    estimator:
      form: paper
      substeps: 1
      measurement_sigma:
        velocity: 0.963168
        rate: 0.1
      initial_sigma:
        u: 4.309872
        v: 3.048
        w: 3.048
        p: 0.707
        q: 0.707
        r: 0.707
        cl: 0.1
        cm_alpha: 0.265

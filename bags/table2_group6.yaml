/**:
  ros__parameters:
    estimator:
      form: paper
      substeps: 1
      measurement_sigma:
        velocity: 0.963168
        rate: 0.1
      initial_sigma:
        u: 3.0475397172460283
        v: 2.155261469056597
        w: 2.155261469056597
        p: 0.49992449429888913
        q: 0.49992449429888913
        r: 0.49992449429888913
        cl: 0.07071067811865477
        cm_alpha: 0.18738329701443512

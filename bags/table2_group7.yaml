/**:
  ros__parameters:
    estimator:
      form: paper
      substeps: 1
      measurement_sigma:
        velocity: 0.963168
        rate: 0.1
      initial_sigma:
        u: 6.095079434492057
        v: 4.310522938113194
        w: 4.310522938113194
        p: 0.9998489885977783
        q: 0.9998489885977783
        r: 0.9998489885977783
        cl: 0.14142135623730953
        cm_alpha: 0.37476659402887025

# Simulator node settings (ROS only); the flight itself is config/table1.yaml.
/**:
  ros__parameters:
    simulator:
      rate_factor: 1.0                   # 1: real time; 10: ten times faster; 0: as fast as it goes
      loop: false                        # start the flight again at the end (stamps go back)
      start_time: 0.0                    # s: stamp of the first sample
      frame_id: base_link_frd            # body FRD axes (REP 147)
      world_frame_id: map_ned            # the flat-earth NED frame of the truth pose
      publish_orientation: false         # IMU orientation: true attitude, or unknown (REP 145)
      velocity_type: TwistWithCovarianceStamped   # the 'velocity' topic's type: that, TwistStamped or Odometry
                                         # (a navigation solution's layout)
      publish_clock: true                # publish /clock at every sample (the sim-time source)
      qos_depth: 1000                    # history depth of every publisher (reliable)
      wait_for_subscribers: 2            # hold the flight until this many subscriptions on the sensor topics,
                                         # of nodes that read the IMU (2: one flight-form estimator's imu and
                                         # velocity; 1: one reading the IMU alone; 0: fly at once, whoever
                                         # listens)
      start_delay: 0.5                   # s: of wall time after that, for the readers' side to match too
      unpaced_burst: 1                   # samples per timer tick when unpaced, /clock after the last: more
                                         # keeps an executor's wait cost off every sample, but a subscriber
                                         # that takes one message a wait (not the estimator: it drains its
                                         # inputs) then falls behind

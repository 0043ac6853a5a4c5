# Bag player node settings (ROS only). The bag itself is given as 'player BAG' or player.bag.
/**:
  ros__parameters:
    player:
      bag: ""                            # a .mcap file, a bag folder, or a folder of split .mcap files
      rate: 1.0                          # 1: recorded pace; 10: ten times faster; 0: as fast as it goes
      start_offset: 0.0                  # s after the bag's first message
      loop: false                        # play again from the start offset at the end (time goes back)
      topics: [""]                       # topics to play ("" or none: all)
      remap: [""]                        # FROM:=TO, e.g. /imu/data:=/imu
      clock: true                        # publish /clock at every message (the sim-time source)
      qos_depth: 1000                    # history depth of every publisher (reliable)
      wait_for_subscribers: 0            # hold playback until this many subscriptions are matched
      wait_for_topics: ["/imu", "/velocity"]  # hold playback until each of these that it plays (as
                                         # published, after remap) has a subscriber ("": none)
      wait_timeout: 60.0                 # s to hold it before giving up (an error naming what it waited for)
      salvage: false                     # play what a damaged bag still holds, warning what was lost
      unpaced_burst: 1                   # messages per timer tick when unpaced, /clock after the last:
                                         # more keeps an executor's wait cost off every message, but a
                                         # subscriber that takes one message a wait (not the
                                         # estimator: it drains its inputs) then falls behind

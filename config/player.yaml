# Bag player node settings (ROS only). The bag itself is given as 'player BAG' or player.bag.
#
# QoS: every played topic (and /clock) is published reliable, volatile, KEEP_LAST qos_depth,
# whatever the bag recorded as offered. A KEEP_LAST writer makes room by dropping its oldest sample,
# acknowledged or not (a subscriber that fell behind loses what its transport dropped and the writer
# no longer holds), so no topic ever has more than qos_depth messages that its reliable subscribers
# have not all acknowledged: at that count, and after the last message, playback waits for their
# acknowledgements (best-effort subscribers and /clock are not waited for), logging a wait over 0.1
# s; a wait over ack_timeout stops the player (exit 1) naming, per topic, how many are unconfirmed
# and from where. The executable's writers heartbeat every 50 ms, not Fast DDS's 3 s
# (player_fastdds.xml, beside this).
/**:
  ros__parameters:
    player:
      bag: ""                            # a .mcap file, a bag folder, or a folder of split .mcap files
      rate: 1.0                          # 1: recorded pace; 10: ten times faster; 0: as fast as it goes
      start_offset: 0.0                  # s: after the bag's first message
      loop: false                        # play again from the start offset at the end (time goes back)
      topics: [""]                       # topics to play ("" or none: all)
      remap: [""]                        # FROM:=TO, e.g. /imu/data:=/imu
      clock: true                        # publish /clock at every message (the sim-time source)
      qos_depth: 1000                    # history depth of every publisher (reliable): at most this many
                                         # messages of a topic go out unacknowledged
      wait_for_subscribers: 0            # hold playback until this many subscriptions are matched
      wait_for_topics: ["/imu", "/velocity"]   # hold playback until each of these that it plays (as published,
                                         # after remap) has a subscriber ("": none)
      wait_timeout: 60.0                 # s: to hold it before giving up (an error naming what it waited for)
      ack_timeout: 10.0                  # s: to wait for acknowledgements before stopping. A KEEP_LAST
                                         # subscriber's DDS layer acknowledges on receipt, whatever its
                                         # callbacks do, and asks for a lost sample again at the writer's next
                                         # heartbeat (Fast DDS: every 3 s); more means its process is not
                                         # running. Under Fast DDS's 20 s lease, after which it would be
                                         # unmatched, missing messages with nothing said: the player gives up
                                         # first, and says so
      salvage: false                     # play what a damaged bag still holds, warning what was lost
      unpaced_burst: 1                   # messages per timer tick when unpaced, /clock after the last: more
                                         # keeps an executor's wait cost off every message, but a subscriber
                                         # that takes one message a wait (not the estimator: it drains its
                                         # inputs) then falls behind

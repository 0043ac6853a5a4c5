<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS settings of the player's process (FASTRTPS_DEFAULT_PROFILES_FILE, unless already set).
     Its writers announce what they sent every 50 ms rather than Fast DDS's 3 s: a subscriber that
     missed a sample asks for it again, and acknowledges it, only when told what was sent, and a
     player waiting for acknowledgements sends nothing else that would tell it. 50 ms keeps such a
     repair within one of the player's 0.1 s waits (nodes/player.py ACK_SLICE). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="player_writers" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>

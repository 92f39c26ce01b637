<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS defaults for the cell's nodes (nodes.common.run_node points
     FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set already).

     A reliable writer resends what a reader missed when the reader answers its heartbeat;
     Fast DDS sends one every 3 s by default. On a loaded machine a fragment of a 4 MB image
     is now and then dropped on the way to a busy reader, and the image then came seconds
     late (capture and cloud stages of 2 to 3 s in the cell benchmark). A heartbeat every
     50 ms recovers it within tens of milliseconds; with everything acknowledged no
     heartbeat is sent, so an idle cell costs nothing more. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="workpiece_grasp_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>

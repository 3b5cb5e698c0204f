<?xml version="1.0" encoding="UTF-8"?>
<!-- The default Fast DDS configuration of cmaml_ros processes (ros/session.py), used only
     when FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE is not set.
     - Every participant re-announces itself every 0.5 s instead of Fast DDS's 3 s, so a
       process that joins the graph (a `cmaml-ros node list`, a new node) has heard from
       every other one within about half a second; on localhost discovery that is a few
       small packets a second per process.
     - A reliable writer's heartbeat every 0.1 s instead of 3 s: its readers acknowledge
       within about that, so a node that waits for its last messages to be acknowledged
       before it stops (the learner's policy and metrics) waits 0.1 s, not 2-3 s (0.5 s
       was its bound, so it warned at every stop). A few small packets a second per writer.
     - Fast DDS's own log goes to stderr, every level (its default consumer writes to stdout):
       a tool's stdout is its answer alone (`param get` printed a shared-memory transport
       error before the value once).
     Everything else stays rmw_fastrtps's default. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="cmaml_ros_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="cmaml_ros_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
  <log>
    <use_default>FALSE</use_default>
    <consumer>
      <class>StdoutErrConsumer</class>
      <property>
        <name>stderr_threshold</name>
        <value>Log::Kind::Info</value>
      </property>
    </consumer>
  </log>
</dds>

<?xml version="1.0" encoding="UTF-8"?>
<!-- The default Fast DDS configuration of cmaml_ros processes (ros/session.py), used only
     when FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE is not set.
     - Every participant re-announces itself every 0.5 s instead of Fast DDS's 3 s, so a
       process that joins the graph (a `cmaml-ros node list`, a new node) has heard from
       every other one within about half a second; on localhost discovery that is a few
       small packets a second per process.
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

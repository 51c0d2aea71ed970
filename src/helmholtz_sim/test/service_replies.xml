<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the nodes the test harness (conftest.py) starts: a service's reply
  writer waits up to 10 s, not Fast DDS's 100 ms, for the calling client's reply reader to be
  matched before it gives the reply up. rmw_fastrtps waits that long (the writer's
  reliability max_blocking_time, rmw_response.cpp) and then drops the reply with "client will
  not receive response" (ros2/rmw_fastrtps#842): a new client sees the service ready once
  its own endpoints matched, but the server may learn of the client's reply reader later,
  and on a loaded machine later than 100 ms. The wait ends as soon as the reader is matched.
  rmw_fastrtps applies the profile named "service" to every service's reply writer; nothing
  else reads it.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="service">
      <qos>
        <reliability>
          <max_blocking_time><sec>10</sec><nanosec>0</nanosec></max_blocking_time>
        </reliability>
      </qos>
    </data_writer>
  </profiles>
</dds>

rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 454880000000
  files:
  - duration:
      nanoseconds: 454880000000
    message_count: 22745
    path: handheld_qmc5883l.mcap
    starting_time:
      nanoseconds_since_epoch: 0
  message_count: 22745
  relative_file_paths:
  - handheld_qmc5883l.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 0
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 22745
    topic_metadata:
      name: /imu/mag
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/MagneticField
      type_description_hash: 
        RIHS01_e80f32f56a20486c9923008fc1a1db07bbb273cbbf6a5b3bfa00835ee00e4dff
  version: 9

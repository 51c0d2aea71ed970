rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 21891897039
  files:
  - duration:
      nanoseconds: 21891897039
    message_count: 12245
    path: orsted_scalar.mcap
    starting_time:
      nanoseconds_since_epoch: 1797455766951703763
  message_count: 12245
  relative_file_paths:
  - orsted_scalar.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1797455766951703763
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 193
    topic_metadata:
      name: /field_command
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 0
        durability: transient_local
        history: unknown
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: magcal_msgs/msg/FieldCommand
      type_description_hash: 
        RIHS01_70f81f6203a8d84dea0b03d77cca37a8a88bb8fd8a3f8346045a487c2e80568a
  - message_count: 9601
    topic_metadata:
      name: /magnetic_field
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 0
        durability: volatile
        history: unknown
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/MagneticField
      type_description_hash: 
        RIHS01_e80f32f56a20486c9923008fc1a1db07bbb273cbbf6a5b3bfa00835ee00e4dff
  - message_count: 961
    topic_metadata:
      name: /temperature/electronics
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 0
        durability: volatile
        history: unknown
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/Temperature
      type_description_hash: 
        RIHS01_72514a14126ab9f8a9abec974c78e5610a367b59db5da355ff1fb982d5bad4b8
  - message_count: 961
    topic_metadata:
      name: /temperature/sensor
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 0
        durability: volatile
        history: unknown
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/Temperature
      type_description_hash: 
        RIHS01_72514a14126ab9f8a9abec974c78e5610a367b59db5da355ff1fb982d5bad4b8
  - message_count: 385
    topic_metadata:
      name: /scalar_field
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 0
        durability: transient_local
        history: unknown
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: magcal_msgs/msg/ScalarField
      type_description_hash: 
        RIHS01_657531deca04cc40c7d6f5b2513056b02c8a5323056fe130cdb2d73f4fd26a61
  - message_count: 1
    topic_metadata:
      name: /calibration_node/calibration
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 0
        durability: transient_local
        history: unknown
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: magcal_msgs/msg/Calibration
      type_description_hash: 
        RIHS01_b85a9035c51487977618ee534dbf248ea891d3b37c7cc82d448a6fc287dc3dda
  - message_count: 143
    topic_metadata:
      name: /calibration_node/status
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 0
        durability: volatile
        history: unknown
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: magcal_msgs/msg/CalibrationStatus
      type_description_hash: 
        RIHS01_d5ef5df5a761d8e59558dc30b38b852338853ee7c03ce9f3b1530bd8ef2f4b48
  version: 9

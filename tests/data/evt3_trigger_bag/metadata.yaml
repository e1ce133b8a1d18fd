rosbag2_bagfile_information:
  version: 5
  storage_identifier: sqlite3
  duration:
    nanoseconds: 840424716
  starting_time:
    nanoseconds_since_epoch: 1691878988653097653
  message_count: 105
  topics_with_message_count:
    - topic_metadata:
        name: /event_camera/events
        type: event_camera_msgs/msg/EventPacket
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      message_count: 105
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - test_data_evt3_trigger_0.db3
  files:
    - path: test_data_evt3_trigger_0.db3
      starting_time:
        nanoseconds_since_epoch: 1691878988653097653
      duration:
        nanoseconds: 840424716
      message_count: 105
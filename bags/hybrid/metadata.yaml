rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 150933451
  files:
  - duration:
      nanoseconds: 150933451
    message_count: 247
    path: hybrid.mcap
    starting_time:
      nanoseconds_since_epoch: 1699999999999066549
  message_count: 247
  relative_file_paths:
  - hybrid.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1699999999999066549
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 151
    topic_metadata:
      name: /prophesee/events
      offered_qos_profiles: []
      serialization_format: cdr
      type: event_camera_msgs/msg/EventPacket
      type_description_hash: 
        RIHS01_d6fa176260b1f37e5a40845305315e150a0f18191241eb64f407442aa29844aa
  - message_count: 6
    topic_metadata:
      name: /frame_camera/exposure
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Int32
      type_description_hash: 
        RIHS01_b6578ded3c58c626cfe8d1a6fb6e04f706f97e9f03d2727c9ff4e74b1cef0deb
  - message_count: 6
    topic_metadata:
      name: /frame_camera/image_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  - message_count: 84
    topic_metadata:
      name: /frame_camera/ground_truth/image_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  version: 9

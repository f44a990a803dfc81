# deblur_node parameters (defaults). Generated from deblursr_ros/params.py: keep them in step
# (test/ros/test_layout.py checks). Load with --ros-args --params-file config/deblur_node.yaml.
/**:
  ros__parameters:
    event_msg_type: 'event_packet'
    event_qos: 'best_effort'
    event_queue_depth: 1000
    event_clock: 'auto'
    image_qos: 'reliable'
    image_queue_depth: 10
    stamp_position: 'mid'
    exposure_source: 'auto'
    exposure_us: 5000
    trigger_channel: -1
    trigger_exposure_start: 'rising'
    event_to_frame_homography: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    frames_per_exposure: 14
    output_rate_hz: 0.0
    output_encoding: 'mono8'
    scale: 1
    model: 'fast'
    device: 'cpu'
    warm_up_size: ''
    frame_noise: -1.0
    contrast_threshold: 0.0
    contrast_threshold_off: 0.0
    threshold_smoothing: 0.8
    threshold_interval: 4
    precision: 'fp32'
    num_threads: 0
    inference_workers: 2
    executor: 'events'
    static_frames: true
    window_timeout_s: 0.5
    max_buffer_events: 5000000
    max_buffer_duration_s: 2.0
    max_pending_frames: 8
    max_queued_windows: 2
    time_jump_s: 1.0
    diagnostics_period_s: 1.0
    log_throttle_s: 5.0

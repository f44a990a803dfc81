<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>deblursr_ros</name>
  <version>0.1.0</version>
  <description>Event-based motion deblurring (DeblurSR, AAAI 2024): turns a blurry frame plus the events of its
    exposure into a sharp high-rate video, live on ROS 2.</description>
  <maintainer email="dev@deblursr.local">DeblurSR developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <!-- ROS: the node, the replay and the message conversion -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>event_camera_msgs</exec_depend>
  <!-- dvs_msgs is optional: only event_msg_type:=dvs subscribes to it (the node imports it only
       then). Set DEBLURSR_DVS_MSGS=1 when resolving dependencies (rosdep) to have it installed. -->
  <exec_depend condition="$DEBLURSR_DVS_MSGS == 1">dvs_msgs</exec_depend>
  <!-- event_array_msgs (the legacy EventArray) likewise: only event_msg_type:=event_array
       subscribes to it; bags of it are read without it. DEBLURSR_EVENT_ARRAY_MSGS=1 installs it. -->
  <exec_depend condition="$DEBLURSR_EVENT_ARRAY_MSGS == 1">event_array_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Python: the library (setup.py INSTALL_REQUIRES) and the tools (setup.py extras 'ros', 'train') -->
  <exec_depend>python3-pytorch-pip</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-skimage</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-aedat-pip</exec_depend>
  <exec_depend>python3-h5py</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-psutil</test_depend>
  <test_depend>python3-ruff-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

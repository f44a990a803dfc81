# Wire-compatible copy of the legacy event_array_msgs EventArray (ros-event-camera's msg_ros2/EventArray.msg,
# the package event_camera_msgs was renamed from): EventPacket's fields under the old type name.
# Type hash: RIHS01_4d9e7f80b4b36e539f2691dbbc8066ff7d58d64981df6cb2b04fd305ee436030.
std_msgs/Header header
uint32 height         # sensor height in pixels
uint32 width          # sensor width in pixels
uint64 seq            # sequence number, to detect lost messages
uint64 time_base      # event time = time_base + decoded event time
string encoding       # "evt3", "mono", "trigger"
bool is_bigendian     # byte order of the events buffer
uint8[] events        # encoded events

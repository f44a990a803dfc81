# Wire-compatible copy of ros-event-camera/event_camera_msgs EventPacket (Jazzy).
# Type hash must stay RIHS01_d6fa176260b1f37e5a40845305315e150a0f18191241eb64f407442aa29844aa.
std_msgs/Header header
uint32 height         # sensor height in pixels
uint32 width          # sensor width in pixels
uint64 seq            # sequence number, to detect lost messages
uint64 time_base      # event time = time_base + decoded event time
string encoding       # "evt3", "libcaer_cmp", "libcaer", "mono"
bool is_bigendian     # byte order of the events buffer
uint8[] events        # encoded events

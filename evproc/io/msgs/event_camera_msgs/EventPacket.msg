# event_camera_msgs/EventPacket (ros-event-camera/event_camera_msgs): a packet of events in a
# compact binary encoding ('evt3': raw Prophesee EVT 3.0 words; 'mono': 64-bit words, bit 63
# polarity, bits 48-62 y, 32-47 x, 0-31 dt in ns after time_base; 'libcaer_cmp': 16-bit words of
# event_camera_codecs' libcaer_cmp encoder, times in us after time_base).
std_msgs/Header header
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
